"""Rendering the arm's cameras with TinyRenderer, in the base frame (z up).

The projection is the SITL camera's (:func:`sitl.camera.projection_matrix`, measured to
put a point where ``K @ T_cam_base @ p`` says, OpenCV pixel centres); only the view
matrix differs, because the arm's world frame is its base, not NED. Depth is metric,
along the optical axis; where nothing was drawn it equals ``far_m``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pybullet as pb

from i2s_flight.frames import make_transform
from i2s_flight.types import Frame, Intrinsics
from manipulation.poses import check_transform
from sitl.camera import pose_from_T, projection_matrix

# OpenCV optical frame (x right, y down, z forward) -> OpenGL eye frame (x right, y up, z back).
_T_CAM_GL = make_transform(np.diag([1.0, -1.0, -1.0]), np.zeros(3))


@dataclass(frozen=True)
class Light:
    """TinyRenderer's light. ``direction_base`` points from the scene toward the light."""

    direction_base: tuple[float, float, float] = (0.3, 0.2, 1.0)
    color_rgb: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.6
    diffuse: float = 0.35
    specular: float = 0.05

    @classmethod
    def random(cls, rng: np.random.Generator) -> Light:
        az, el = rng.uniform(0.0, 2 * np.pi), np.radians(rng.uniform(40.0, 80.0))
        d = (np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el))
        tint = rng.uniform(0.85, 1.0, size=3)
        tint = tint / tint.max()
        return cls(
            direction_base=tuple(float(v) for v in d),  # type: ignore[arg-type]
            color_rgb=tuple(float(v) for v in tint),  # type: ignore[arg-type]
            ambient=float(rng.uniform(0.5, 0.7)),
            diffuse=float(rng.uniform(0.3, 0.5)),
            specular=float(rng.uniform(0.0, 0.1)),
        )

    def kwargs(self) -> dict[str, Any]:
        return dict(
            lightDirection=list(self.direction_base),
            lightColor=list(self.color_rgb),
            lightDistance=10.0,
            lightAmbientCoeff=self.ambient,
            lightDiffuseCoeff=self.diffuse,
            lightSpecularCoeff=self.specular,
            shadow=0,
        )

    def to_json(self) -> dict[str, Any]:
        return {
            "direction_base": list(self.direction_base),
            "color_rgb": list(self.color_rgb),
            "ambient": self.ambient,
            "diffuse": self.diffuse,
            "specular": self.specular,
        }


def view_matrix(T_base_cam: np.ndarray) -> np.ndarray:
    """Base -> OpenGL eye transform, row-major 4x4."""
    T_base_gl = np.asarray(T_base_cam, dtype=np.float64) @ _T_CAM_GL
    R, t = T_base_gl[:3, :3], T_base_gl[:3, 3]
    return make_transform(R.T, -R.T @ t)


@dataclass
class CameraModel:
    """One camera's intrinsics and clip planes; :meth:`render` draws a client's scene."""

    name: str  # "wrist" or "overhead"
    size_px: int = 128
    vfov_deg: float = 60.0
    near_m: float = 0.01
    far_m: float = 4.0
    intrinsics: Intrinsics = field(init=False)

    def __post_init__(self) -> None:
        if not 8 <= int(self.size_px) <= 1024:
            raise ValueError(f"CameraModel.size_px: need 8..1024, got {self.size_px}")
        if not 1.0 <= self.vfov_deg <= 170.0:
            raise ValueError(f"CameraModel.vfov_deg: need 1..170, got {self.vfov_deg}")
        self.intrinsics = Intrinsics.from_fov(self.size_px, self.size_px, self.vfov_deg)
        P = projection_matrix(self.intrinsics, self.near_m, self.far_m)
        self._proj = tuple(P.T.reshape(-1).tolist())  # PyBullet wants column-major

    @property
    def child_frame(self) -> str:
        return f"cam_{self.name}"

    def render(
        self,
        client_id: int,
        T_base_cam: np.ndarray,
        light: Light,
        *,
        stamp_s: float,
        index: int,
        with_depth: bool = True,
    ) -> Frame:
        T = check_transform(T_base_cam, "T_base_cam")
        view = tuple(view_matrix(T).T.reshape(-1).tolist())
        n = self.size_px
        _, _, rgba, zbuf, _ = pb.getCameraImage(
            n,
            n,
            viewMatrix=view,
            projectionMatrix=self._proj,
            renderer=pb.ER_TINY_RENDERER,
            flags=pb.ER_NO_SEGMENTATION_MASK,
            physicsClientId=client_id,
            **light.kwargs(),
        )
        rgb = np.ascontiguousarray(np.asarray(rgba, dtype=np.uint8).reshape(n, n, 4)[:, :, :3])
        depth = None
        if with_depth:
            d = np.asarray(zbuf, dtype=np.float64).reshape(n, n)
            f, nr = self.far_m, self.near_m
            depth = (f * nr / (f - (f - nr) * d)).astype(np.float32)
        return Frame(
            rgb=rgb,
            stamp_s=float(stamp_s),
            intrinsics=self.intrinsics,
            index=int(index),
            pose_true=pose_from_T(T, parent="base", child=self.child_frame),
            depth_m=depth,
        )

    def project(self, T_base_cam: np.ndarray, p_base_m: np.ndarray) -> np.ndarray | None:
        """Pixel (u, v) of a base-frame point, or None if it is behind the camera."""
        T = np.asarray(T_base_cam, dtype=np.float64)
        p_cam = T[:3, :3].T @ (np.asarray(p_base_m, dtype=np.float64) - T[:3, 3])
        if p_cam[2] <= self.near_m:
            return None
        uvw = self.intrinsics.K @ p_cam
        return uvw[:2] / uvw[2]

    def sees(self, T_base_cam: np.ndarray, p_base_m: np.ndarray, margin_frac: float = 0.1) -> bool:
        """True if the point projects inside the image, ``margin_frac`` of it from the edges."""
        uv = self.project(T_base_cam, p_base_m)
        if uv is None:
            return False
        lo, hi = margin_frac * self.size_px, (1.0 - margin_frac) * self.size_px - 1.0
        return bool(lo <= uv[0] <= hi and lo <= uv[1] <= hi)
