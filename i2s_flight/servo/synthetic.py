"""A procedural textured room rendered with numpy: known poses and exact depth, no simulator.

For tests and benchmarks of the vision core where the PyBullet world is absent: the camera
sits inside an axis-aligned box whose walls carry a smooth band-limited 3D texture (sums of
random sinusoids of the hit point, so it stays put on the walls as the camera moves). Poses are
``T_world_cam`` 4x4 (camera optical axes: x right, y down, z forward); ``render`` returns the
RGB image and the depth along the optical axis, exactly.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from i2s_flight.frames import make_transform, rotvec_to_matrix
from i2s_flight.types import Frame, Intrinsics, Pose


def pose_from_motion(t_m: np.ndarray, rotvec_rad: np.ndarray) -> np.ndarray:
    """4x4 ``T_a_b`` with translation ``t_m`` and rotation vector ``rotvec_rad``."""
    return make_transform(rotvec_to_matrix(rotvec_rad), np.asarray(t_m, dtype=np.float64))


@dataclass
class TexturedRoom:
    """Box ``[lo, hi]`` (world metres) with a seeded procedural texture on its walls."""

    seed: int = 0
    lo_m: tuple[float, float, float] = (-2.0, -1.5, -1.0)
    hi_m: tuple[float, float, float] = (2.0, 1.5, 4.0)
    n_waves: int = 24
    min_wavelength_m: float = 0.12
    max_wavelength_m: float = 1.5
    _k: np.ndarray = field(init=False, repr=False)
    _phase: np.ndarray = field(init=False, repr=False)
    _amp: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        rng = np.random.default_rng(self.seed)
        dirs = rng.normal(size=(self.n_waves, 3))
        dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
        wavelength = np.exp(
            rng.uniform(np.log(self.min_wavelength_m), np.log(self.max_wavelength_m), self.n_waves)
        )
        self._k = dirs * (2.0 * np.pi / wavelength)[:, None]  # (n, 3) rad/m
        self._phase = rng.uniform(0.0, 2.0 * np.pi, self.n_waves)
        amp = rng.uniform(0.3, 1.0, size=(self.n_waves, 3))  # per-wave colour weights
        self._amp = amp / np.sqrt(np.sum(amp**2, axis=0, keepdims=True))

    def texture(self, p_w: np.ndarray) -> np.ndarray:
        """RGB in [0, 1] at world points (M, 3)."""
        s = np.sin(p_w @ self._k.T + self._phase)  # (M, n)
        rgb = 0.5 + 0.3 * (s @ self._amp)  # (M, 3), std about 0.3 / sqrt(2)
        return np.clip(rgb, 0.0, 1.0)

    def render(
        self, T_world_cam: np.ndarray, intrinsics: Intrinsics
    ) -> tuple[np.ndarray, np.ndarray]:
        """(rgb HxWx3 uint8, depth_m HxW float32 along the optical axis) seen from ``T_world_cam``."""
        R, o = T_world_cam[:3, :3], T_world_cam[:3, 3]
        lo, hi = np.array(self.lo_m), np.array(self.hi_m)
        if not (np.all(o > lo) and np.all(o < hi)):
            raise ValueError(f"TexturedRoom.render: camera at {o} is outside the room {lo}..{hi}")
        w, h = intrinsics.width, intrinsics.height
        u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
        d_c = np.stack(
            [
                (u - intrinsics.cx) / intrinsics.fx,
                (v - intrinsics.cy) / intrinsics.fy,
                np.ones_like(u),
            ],
            axis=-1,
        ).reshape(-1, 3)
        d_w = d_c @ R.T
        with np.errstate(divide="ignore", invalid="ignore"):
            t_axis = np.where(d_w > 0, (hi - o) / d_w, np.where(d_w < 0, (lo - o) / d_w, np.inf))
        t = t_axis.min(axis=1)  # parameter along d_c, whose z is 1: t is the optical depth
        rgb = self.texture(o + t[:, None] * d_w)
        rgb8 = np.round(rgb * 255.0).astype(np.uint8).reshape(h, w, 3)
        return rgb8, t.reshape(h, w).astype(np.float32)

    def frame(
        self, T_world_cam: np.ndarray, intrinsics: Intrinsics, stamp_s: float = 0.0, index: int = 0
    ) -> Frame:
        """A :class:`Frame` with the true pose (parent "world") and depth."""
        from i2s_flight.frames import matrix_to_quat

        rgb, depth = self.render(T_world_cam, intrinsics)
        pose = Pose(
            T_world_cam[:3, 3], matrix_to_quat(T_world_cam[:3, :3]), parent="world", child="camera"
        )
        return Frame(rgb, stamp_s, intrinsics, index=index, pose_true=pose, depth_m=depth)
