"""Depth for the interaction matrix, by name: flow-magnitude proxies, the sim's depth, a constant.

The flow proxies ("FlowDepth") read ``m = ||F(I_t, I_{t-1})||`` in pixels at the sampled grid
(flow from the current to the previous frame) and map it to a relative depth; only relative
depth matters, the controller gain absorbs the scale:

- ``dfvs``     ``Z = 1 / m``                                  (DFVS / DeepMPCVS)
- ``rtvs``     ``Z = 0.6 * (sigmoid(1 / m) - 0.5)``           (RTVS)
- ``pybullet`` ``Z = 0.1 / ((1 + exp(-1 / m)) - 0.5)``        (RTVS' PyBullet variant)
- ``true``     the simulator's depth along the optical axis (``Frame.depth_m``)
- ``constant`` one depth everywhere

Guards (what upstream lacks): ``m`` is clipped to ``[min_flow_px, max_flow_px]``; non-finite ``m`` and
non-finite or non-positive depths are replaced by the median of the valid ones. With no
previous frame (the first step) or no parallax at all (median ``m < min_flow_px``: hovering)
the flow says nothing about depth; the proxy then returns its fallback: the sim's depth when
``use_true_first`` and one is given (DFVS' first step), otherwise ``fallback_m``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from i2s_flight.flow.base import FlowEstimator
from i2s_flight.flow.checks import check_flow
from i2s_flight.registry import Registry
from i2s_flight.servo.interaction import SampleGrid
from i2s_flight.types import Frame


@runtime_checkable
class DepthProxy(Protocol):
    """Depth (n,) at the grid points from the flow magnitude and/or the sim's depth there.

    ``m_px``: flow magnitude (n,) in pixels from the current to the previous frame, ``None``
    without a previous frame; ``depth_true_m``: the sim's depth (n,), ``None`` on real cameras.
    """

    name: str
    needs_flow: bool  # whether the caller must compute F(I_t, I_{t-1})

    def __call__(
        self, n: int, m_px: np.ndarray | None = None, depth_true_m: np.ndarray | None = None
    ) -> np.ndarray: ...


DEPTH_PROXIES: Registry[DepthProxy] = Registry("depth proxy")


def _fill_invalid(z: np.ndarray, what: str) -> np.ndarray:
    """Replace non-finite or non-positive entries by the median of the valid ones."""
    ok = np.isfinite(z) & (z > 0)
    if ok.all():
        return z
    if not ok.any():
        raise ValueError(f"{what}: no finite positive depth among {z.size} samples")
    out = z.copy()
    out[~ok] = np.median(z[ok])
    return out


def _check_samples(name: str, a: np.ndarray | None, n: int) -> np.ndarray | None:
    if a is None:
        return None
    a = np.asarray(a, dtype=np.float64)
    if a.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {a.shape}")
    return a


def _check_n(name: str, n: int) -> None:
    if n < 1:
        raise ValueError(f"{name}.n: expected >= 1 sample, got {n}")


@dataclass
class _FlowDepth:
    """Base of the flow-magnitude proxies; subclasses define :meth:`formula`."""

    fallback_m: float = 1.0
    use_true_first: bool = True
    min_flow_px: float = 0.05
    max_flow_px: float = 1000.0
    name = "flow-depth"
    needs_flow = True

    def __post_init__(self) -> None:
        if not (np.isfinite(self.fallback_m) and self.fallback_m > 0):
            raise ValueError(
                f"{self.name}.fallback_m: expected finite and > 0, got {self.fallback_m}"
            )
        if not (np.isfinite(self.min_flow_px) and 0 < self.min_flow_px < self.max_flow_px):
            raise ValueError(
                f"{self.name}: expected 0 < min_flow_px < max_flow_px, got "
                f"{self.min_flow_px} and {self.max_flow_px}"
            )

    def formula(self, m_px: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def fallback(self, n: int, depth_true_m: np.ndarray | None) -> np.ndarray:
        if self.use_true_first and depth_true_m is not None:
            return _fill_invalid(depth_true_m, f"{self.name}: depth_true_m")
        return np.full(n, self.fallback_m)

    def __call__(
        self, n: int, m_px: np.ndarray | None = None, depth_true_m: np.ndarray | None = None
    ) -> np.ndarray:
        _check_n(self.name, n)
        m = _check_samples(f"{self.name}.m_px", m_px, n)
        d = _check_samples(f"{self.name}.depth_true_m", depth_true_m, n)
        if m is None:
            return self.fallback(n, d)
        finite = np.isfinite(m)
        if not finite.any() or np.median(m[finite]) < self.min_flow_px:
            return self.fallback(n, d)
        m = np.where(finite, m, np.median(m[finite]))
        with np.errstate(over="ignore"):
            z = self.formula(np.clip(m, self.min_flow_px, self.max_flow_px))
        return _fill_invalid(z, self.name)


@dataclass
class DFVSDepth(_FlowDepth):
    """``Z = 1 / m`` (DFVS / DeepMPCVS); first step: the sim's depth if given."""

    name = "dfvs"

    def formula(self, m_px: np.ndarray) -> np.ndarray:
        return 1.0 / m_px


def _sigmoid(a: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + np.exp(-a))


@dataclass
class RTVSDepth(_FlowDepth):
    """``Z = 0.6 * (sigmoid(1 / m) - 0.5)`` (RTVS); values in (0, 0.3]."""

    fallback_m: float = float(0.6 * (1.0 / (1.0 + np.exp(-1.0)) - 0.5))  # formula at m = 1 px
    use_true_first: bool = False
    name = "rtvs"

    def formula(self, m_px: np.ndarray) -> np.ndarray:
        return 0.6 * (_sigmoid(1.0 / m_px) - 0.5)


@dataclass
class PyBulletDepth(_FlowDepth):
    """``Z = 0.1 / ((1 + exp(-1 / m)) - 0.5)`` (RTVS' PyBullet code); values in [0.067, 0.2)."""

    fallback_m: float = float(0.1 / ((1.0 + np.exp(-1.0)) - 0.5))  # formula at m = 1 px
    use_true_first: bool = False
    name = "pybullet"

    def formula(self, m_px: np.ndarray) -> np.ndarray:
        return 0.1 / ((1.0 + np.exp(-1.0 / m_px)) - 0.5)


@dataclass
class TrueDepth:
    """The simulator's depth along the optical axis; invalid pixels (sky) take the median."""

    name = "true"
    needs_flow = False

    def __call__(
        self, n: int, m_px: np.ndarray | None = None, depth_true_m: np.ndarray | None = None
    ) -> np.ndarray:
        _check_n(self.name, n)
        d = _check_samples("true.depth_true_m", depth_true_m, n)
        if d is None:
            raise ValueError(
                "depth proxy 'true' needs the simulator's depth (Frame.depth_m), got none; "
                "use 'constant' or a flow proxy on a real camera"
            )
        return _fill_invalid(d, "true: Frame.depth_m")


@dataclass
class ConstantDepth:
    """One depth everywhere (``value_m``)."""

    value_m: float = 1.0
    name = "constant"
    needs_flow = False

    def __post_init__(self) -> None:
        if not (np.isfinite(self.value_m) and self.value_m > 0):
            raise ValueError(f"constant.value_m: expected finite and > 0, got {self.value_m}")

    def __call__(
        self, n: int, m_px: np.ndarray | None = None, depth_true_m: np.ndarray | None = None
    ) -> np.ndarray:
        _check_n(self.name, n)
        return np.full(n, self.value_m)


DEPTH_PROXIES.register("dfvs")(DFVSDepth)
DEPTH_PROXIES.register("rtvs")(RTVSDepth)
DEPTH_PROXIES.register("pybullet")(PyBulletDepth)
DEPTH_PROXIES.register("true")(TrueDepth)
DEPTH_PROXIES.register("constant")(ConstantDepth)


def make_depth(name: str, **kwargs: object) -> DepthProxy:
    """Build a registered depth proxy, e.g. ``make_depth("rtvs")``."""
    return DEPTH_PROXIES.create(name, **kwargs)


def depth_at_grid(
    proxy: DepthProxy,
    grid: SampleGrid,
    current: Frame,
    previous: Frame | None,
    flow: FlowEstimator | None,
) -> np.ndarray:
    """Depth (N,) at ``grid`` for ``current``: computes ``F(I_t, I_{t-1})`` when the proxy needs it.

    ``flow`` may be ``None`` for proxies that need no flow.
    """
    depth_true = None
    if current.depth_m is not None:
        dm = np.asarray(current.depth_m)
        if dm.shape != current.rgb.shape[:2]:
            raise ValueError(
                f"Frame.depth_m: shape {dm.shape} does not match the image {current.rgb.shape[:2]}"
            )
        depth_true = grid.sample(dm).astype(np.float64)
    m = None
    if proxy.needs_flow and previous is not None:
        if flow is None:
            raise ValueError(f"depth proxy {proxy.name!r} needs a flow estimator, got None")
        if previous.rgb.shape != current.rgb.shape:
            raise ValueError(
                f"previous frame {previous.rgb.shape} and current frame {current.rgb.shape} differ in size"
            )
        h, w = current.rgb.shape[:2]
        f_prev = check_flow("flow current->previous", flow(current.rgb, previous.rgb), h, w)
        m = np.linalg.norm(grid.sample(f_prev.uv_px).astype(np.float64), axis=1)
    return proxy(grid.n, m, depth_true)


def motion_depth(
    x: np.ndarray,
    y: np.ndarray,
    flow_norm: np.ndarray,
    c_prev_in_cur_m: np.ndarray,
    min_parallax: float = 0.02,
    z_range_m: tuple[float, float] = (0.2, 30.0),
) -> tuple[np.ndarray, np.ndarray]:
    """Metric depth along the optical axis from de-rotated flow and a known camera translation.

    ``x``, ``y`` (N,): normalised coordinates in the current camera; ``flow_norm`` (N, 2): the
    flow current -> previous in normalised units, with the rotation between the two cameras
    removed; ``c_prev_in_cur_m`` (3,): the previous camera's centre in the current camera's
    frame (from the autopilot's position estimate: a VIO or GPS drone knows it). A point at
    depth Z moves by ``(x c_z - c_x, y c_z - c_y) / (Z - c_z)``, so per point
    ``s = 1 / (Z - c_z)`` is the least-squares scale of that direction ``a`` onto the flow.
    Points whose ``|a|`` is under ``min_parallax`` (near the focus of expansion, or too little
    motion) or whose depth falls outside ``z_range_m`` are not observed.
    Returns (depth_m (N,), observed (N,) bool); unobserved depths are NaN.
    """
    c = np.asarray(c_prev_in_cur_m, dtype=np.float64).reshape(3)
    f = np.asarray(flow_norm, dtype=np.float64)
    a = np.stack([x * c[2] - c[0], y * c[2] - c[1]], axis=1)
    aa = np.einsum("ij,ij->i", a, a)
    ok = aa > min_parallax**2
    s = np.where(ok, np.einsum("ij,ij->i", a, f) / np.where(ok, aa, 1.0), np.nan)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = c[2] + 1.0 / s
    ok &= np.isfinite(z) & (z > z_range_m[0]) & (z < z_range_m[1])
    return np.where(ok, z, np.nan), ok


@dataclass
class MotionDepth:
    """Metric depth from the flow between a past frame and the current one and the camera
    motion between them (the autopilot's attitude and position: :func:`motion_depth`), as a
    running per-point estimate: each new frame pair moves it ``gain`` of the way.

    Why: the flow proxies ``Z = f(|F(I_t, I_{t-1})|)`` measure speed as much as depth. At the
    servo's 30 Hz the camera moves 3-15 mm between frames, a flow of 0.1-0.5 px, near the flow's
    noise, so in the door world their median depth wandered from 1.3 to 16.5 (true 3.4 m)
    and with it the servo's gain. This estimate stayed within 10% of the true median.

    Called by the controller with :meth:`update`; ``__call__`` (the :class:`DepthProxy`
    protocol, without motion) gives the last estimate or ``fallback_m``.
    """

    fallback_m: float = 3.0
    gain: float = 0.3
    min_parallax: float = 0.02
    min_observed: float = 0.1  # share of grid points that must be observed for an update
    name = "motion"
    needs_flow = True
    needs_motion = True

    def __post_init__(self) -> None:
        if not (np.isfinite(self.fallback_m) and self.fallback_m > 0):
            raise ValueError(f"motion.fallback_m: expected finite and > 0, got {self.fallback_m}")
        if not 0 < self.gain <= 1:
            raise ValueError(f"motion.gain: expected in (0, 1], got {self.gain}")
        if not 0 <= self.min_observed <= 1:
            raise ValueError(f"motion.min_observed: expected in [0, 1], got {self.min_observed}")
        self._z: np.ndarray | None = None

    def reset(self) -> None:
        self._z = None

    def __call__(
        self, n: int, m_px: np.ndarray | None = None, depth_true_m: np.ndarray | None = None
    ) -> np.ndarray:
        _check_n(self.name, n)
        if self._z is not None and self._z.shape == (n,):
            return self._z.copy()
        return np.full(n, self.fallback_m)

    def update(
        self,
        x: np.ndarray,
        y: np.ndarray,
        flow_norm: np.ndarray,
        c_prev_in_cur_m: np.ndarray,
    ) -> np.ndarray:
        """A new estimate from de-rotated flow (current -> past frame, normalised units) and
        the past camera centre in the current frame; unobserved points keep their estimate
        (or take the observed median)."""
        n = int(np.asarray(x).shape[0])
        prior = self(n)
        z, ok = motion_depth(x, y, flow_norm, c_prev_in_cur_m, self.min_parallax)
        if ok.sum() >= max(8, int(self.min_observed * n)):
            z = np.where(ok, z, float(np.median(z[ok])))
            if self._z is not None and self._z.shape == (n,):
                z = np.where(ok, prior + self.gain * (z - prior), prior)
            self._z = z
        return self(n)


DEPTH_PROXIES.register("motion")(MotionDepth)
