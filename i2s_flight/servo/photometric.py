"""Photometric error and photometric visual servoing (ViSP ``vpFeatureLuminance``).

Photometric VS (Collewet, Marchand, Chaumette, ICRA'08) takes the grey intensities themselves
as features: ``e = I - I*`` at the sampled pixels and, per pixel,
``L_I = -(Ix * Lx + Iy * Ly)`` where ``(Ix, Iy)`` is the image gradient with respect to
normalised coordinates (``fx * dI/du``, ``fy * dI/dv``) and ``Lx``, ``Ly`` are the point
interaction rows. The update is Levenberg-Marquardt as in ViSP's example:
``v = -gain * (H + mu * diag(H))^-1 L_I^T e`` with ``H = L_I^T L_I``; ViSP builds ``L_I`` at
the desired image (``interaction_at="desired"``, its default) with a constant depth.
"""

from __future__ import annotations

import time

import cv2
import numpy as np

from i2s_flight.flow.base import FLOW_ESTIMATORS, FlowEstimator
from i2s_flight.flow.checks import check_rgb, to_gray
from i2s_flight.servo.base import CONTROLLERS, ServoObservation, ServoOutput
from i2s_flight.servo.common import cap_translation, check_observation, finish_output, solve_damped
from i2s_flight.servo.depth import DEPTH_PROXIES, DepthProxy, depth_at_grid
from i2s_flight.servo.dof import DofSpec
from i2s_flight.servo.interaction import SampleGrid, interaction_matrix, make_grid
from i2s_flight.types import Intrinsics

# ViSP's 7-tap derivative filter (vpImageFilter::derivativeFilterX): d/du per pixel.
_DERIV_TAPS = ((1, 2047.0), (2, 913.0), (3, 112.0))
_DERIV_NORM = 8418.0
_DERIV_REACH_PX = 3


def photometric_error(a_rgb: np.ndarray, b_rgb: np.ndarray) -> float:
    """``sum over pixels and channels of (a - b)^2 / (H * W)`` on uint8 RGB, computed in float."""
    a = check_rgb("a_rgb", a_rgb)
    b = check_rgb("b_rgb", b_rgb)
    if a.shape != b.shape:
        raise ValueError(f"photometric_error: images differ in size, {a.shape} and {b.shape}")
    # OpenCV sums the squared uint8 differences exactly (as doubles), ~100x faster than numpy.
    return float(cv2.norm(a, b, cv2.NORM_L2SQR) / (a.shape[0] * a.shape[1]))


def fast_photometric_error(a_rgb: np.ndarray, b_rgb: np.ndarray) -> float:
    """:func:`photometric_error` (sum of squared differences over
    pixels and channels / (H W)) for two checked uint8 images of one size, by OpenCV's exact
    double-precision L2 norm: ~0.01 ms at 256x256 instead of ~1 ms."""
    return float(cv2.norm(a_rgb, b_rgb, cv2.NORM_L2SQR)) / (a_rgb.shape[0] * a_rgb.shape[1])


def gradients_at(grey: np.ndarray, grid: SampleGrid) -> tuple[np.ndarray, np.ndarray]:
    """(dI/du, dI/dv) at the grid points, per pixel, with ViSP's 7-tap derivative filter."""
    g = np.asarray(grey, dtype=np.float64)
    u, v = grid.u_px, grid.v_px
    du = np.zeros(grid.n)
    dv = np.zeros(grid.n)
    for k, w in _DERIV_TAPS:
        du += w * (g[v, u + k] - g[v, u - k])
        dv += w * (g[v + k, u] - g[v - k, u])
    return du / _DERIV_NORM, dv / _DERIV_NORM


def luminance_interaction(
    grey: np.ndarray, grid: SampleGrid, depth_m: np.ndarray, intrinsics: Intrinsics
) -> np.ndarray:
    """``L_I`` (N x 6): ``-(Ix * Lx + Iy * Ly)`` with gradients in normalised units."""
    du, dv = gradients_at(grey, grid)
    ix, iy = du * intrinsics.fx, dv * intrinsics.fy
    L = interaction_matrix(grid.x, grid.y, depth_m)
    return -(ix[:, None] * L[0::2] + iy[:, None] * L[1::2])


class PhotometricVS:
    """Photometric visual servoing; twist in the camera frame.

    ``gain`` (ViSP's lambda, 30) and ``mu`` (0.01) as in ViSP's example, whose simulated
    robot integrates the velocity over 0.04 s; ``stride`` samples every ``stride``-th pixel,
    ``margin_px`` (ViSP: 10) keeps away from the border; ``blur_sigma`` > 0 smooths both
    images first; ``depth`` is a depth proxy name ("constant" 1 m, as ViSP).
    """

    name = "photometric"

    def __init__(
        self,
        gain: float = 30.0,
        mu: float = 0.01,
        stride: int = 2,
        margin_px: int = 10,
        interaction_at: str = "desired",
        blur_sigma: float = 0.0,
        depth: str | DepthProxy = "constant",
        depth_kw: dict[str, object] | None = None,
        flow: str | FlowEstimator = "dis",
        max_speed_m_s: float | None = None,
        dof: DofSpec | str = "camera6",
        seed: int | None = None,
    ) -> None:
        if not (np.isfinite(gain) and gain > 0):
            raise ValueError(f"PhotometricVS.gain: expected finite and > 0, got {gain}")
        if not (np.isfinite(mu) and mu >= 0):
            raise ValueError(f"PhotometricVS.mu: expected finite and >= 0, got {mu}")
        if interaction_at not in ("desired", "current"):
            raise ValueError(
                f"PhotometricVS.interaction_at: expected 'desired' or 'current', got {interaction_at!r}"
            )
        if margin_px < _DERIV_REACH_PX:
            raise ValueError(
                f"PhotometricVS.margin_px: expected >= {_DERIV_REACH_PX}, got {margin_px}"
            )
        if blur_sigma < 0:
            raise ValueError(f"PhotometricVS.blur_sigma: expected >= 0, got {blur_sigma}")
        self.gain, self.mu = float(gain), float(mu)
        self.stride, self.margin_px = stride, margin_px
        self.interaction_at = interaction_at
        self.blur_sigma = blur_sigma
        self.max_speed_m_s = max_speed_m_s
        self.depth: DepthProxy = (
            DEPTH_PROXIES.create(depth, **(depth_kw or {})) if isinstance(depth, str) else depth
        )
        self.flow: FlowEstimator | None = None
        if self.depth.needs_flow:
            self.flow = FLOW_ESTIMATORS.create(flow) if isinstance(flow, str) else flow
        self._grids: dict[Intrinsics, SampleGrid] = {}
        self.dof = dof if isinstance(dof, DofSpec) else DofSpec(dof)  # type: ignore[arg-type]
        self.seed: int | None = seed

    def reset(self, seed: int | None = None) -> None:
        self.seed = seed  # deterministic: nothing random

    def _grey(self, rgb: np.ndarray) -> np.ndarray:
        g: np.ndarray = to_gray(rgb).astype(np.float64)
        if self.blur_sigma > 0:
            g = cv2.GaussianBlur(g, (0, 0), self.blur_sigma)
        return g

    def step(self, obs: ServoObservation, *, R_level_body: np.ndarray | None = None) -> ServoOutput:
        t0 = time.perf_counter()
        check_observation(obs)
        K = obs.current.intrinsics
        grid = self._grids.get(K)
        if grid is None:
            grid = self._grids[K] = make_grid(K, self.stride, self.margin_px)
        # 1. depth at the grid (a constant by default)
        t = time.perf_counter()
        z = depth_at_grid(self.depth, grid, obs.current, obs.previous, self.flow)
        t_depth = time.perf_counter() - t
        # 2. features, error and interaction matrix
        t = time.perf_counter()
        grey, grey_goal = self._grey(obs.current.rgb), self._grey(obs.goal_rgb)
        e = grid.sample(grey) - grid.sample(grey_goal)
        L = luminance_interaction(
            grey_goal if self.interaction_at == "desired" else grey, grid, z, K
        )
        t_inter = time.perf_counter() - t
        # 3. Levenberg-Marquardt step
        t = time.perf_counter()
        if self.dof.kind != "camera6":
            L = L @ self.dof.jacobian(R_level_body)  # solve in the commandable DoF
        H = L.T @ L
        v = -self.gain * solve_damped(H, L.T @ e, self.mu)
        v = cap_translation(v, self.max_speed_m_s)
        t_opt = time.perf_counter() - t
        timings = {"flow": 0.0, "depth": t_depth, "interaction": t_inter, "optimisation": t_opt}
        pe = photometric_error(obs.current.rgb, obs.goal_rgb)
        info = {"feature_error_sq": float(np.einsum("i,i->", e, e)), "n_features": float(grid.n)}
        return finish_output(self.dof.to_twist(v), pe, timings, t0, info)


CONTROLLERS.register("photometric")(PhotometricVS)
