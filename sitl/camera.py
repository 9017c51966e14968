"""Onboard camera rendering with the real intrinsics (TinyRenderer, the world's light).

The projection matrix is built from K, so a 3D point lands exactly where
``K @ T_cam_ned @ p`` says (OpenCV convention: pixel i's centre is at i). TinyRenderer
samples pixel (i, j) at integer screen coordinates and returns rows top-down from a
bottom-up raster, so the principal point enters the matrix as ``1 - 2 cx / W`` and
``2 (cy + 1) / H - 1`` (measured by the marker test in tests/sitl/test_camera.py).

Depth is metric, along the optical axis (z of the camera frame), linearised from the
depth buffer; where nothing was drawn it equals ``far_m``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pybullet as pb

from i2s_flight.frames import (
    R_ENU_NED,
    CameraMount,
    make_transform,
    matrix_to_quat,
    quat_to_matrix,
)
from i2s_flight.types import Frame, Intrinsics, Pose
from sitl.world import World

# OpenCV optical frame (x right, y down, z forward) -> OpenGL eye frame (x right, y up, z back).
_R_CAM_GL = np.diag([1.0, -1.0, -1.0])
_T_ENU_NED = make_transform(R_ENU_NED, np.zeros(3))


@dataclass(frozen=True)
class CameraSpec:
    name: str = "front"
    width: int = 256
    height: int = 256
    vfov_deg: float = 60.0
    rate_hz: float = 30.0
    mount: CameraMount = field(default_factory=CameraMount)
    near_m: float = 0.05
    far_m: float = 40.0
    shadows: bool = False

    def __post_init__(self) -> None:
        if not (1 <= self.width <= 4096 and 1 <= self.height <= 4096):
            raise ValueError(
                f"CameraSpec: size must be within 1..4096, got {self.width}x{self.height}"
            )
        if not 1.0 <= self.vfov_deg <= 170.0:
            raise ValueError(f"CameraSpec.vfov_deg: expected 1..170, got {self.vfov_deg}")
        if not 0.0 < self.near_m < self.far_m:
            raise ValueError(
                f"CameraSpec: need 0 < near_m < far_m, got near={self.near_m}, far={self.far_m}"
            )
        if not self.rate_hz > 0:
            raise ValueError(f"CameraSpec.rate_hz: must be > 0, got {self.rate_hz}")

    @property
    def intrinsics(self) -> Intrinsics:
        return Intrinsics.from_fov(self.width, self.height, self.vfov_deg)


def T_ned_cam(p_ned_m: np.ndarray, q_ned_frd: np.ndarray, mount: CameraMount) -> np.ndarray:
    """Camera pose in NED from the body pose and the mount: ``T_ned_body @ T_body_cam``."""
    T_ned_body = make_transform(quat_to_matrix(np.asarray(q_ned_frd, dtype=np.float64)), p_ned_m)
    return T_ned_body @ mount.T_body_cam


def pose_from_T(T: np.ndarray, parent: str = "ned", child: str = "camera") -> Pose:
    T = np.asarray(T, dtype=np.float64)
    return Pose(p_m=T[:3, 3].copy(), q_wxyz=matrix_to_quat(T[:3, :3]), parent=parent, child=child)


def T_from_pose(pose: Pose) -> np.ndarray:
    return make_transform(quat_to_matrix(pose.q_wxyz), pose.p_m)


def projection_matrix(K: Intrinsics, near_m: float, far_m: float) -> np.ndarray:
    """OpenGL-style projection (row-major 4x4) that reproduces K on TinyRenderer's raster."""
    W, H = K.width, K.height
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * K.fx / W
    P[0, 2] = 1.0 - 2.0 * K.cx / W
    P[1, 1] = 2.0 * K.fy / H
    P[1, 2] = 2.0 * (K.cy + 1.0) / H - 1.0
    P[2, 2] = -(far_m + near_m) / (far_m - near_m)
    P[2, 3] = -2.0 * far_m * near_m / (far_m - near_m)
    P[3, 2] = -1.0
    return P


def view_matrix(T_ned_cam: np.ndarray) -> np.ndarray:
    """World (ENU) -> OpenGL eye transform, row-major 4x4."""
    T_enu_gl = (
        _T_ENU_NED
        @ np.asarray(T_ned_cam, dtype=np.float64)
        @ make_transform(_R_CAM_GL, np.zeros(3))
    )
    R, t = T_enu_gl[:3, :3], T_enu_gl[:3, 3]
    return make_transform(R.T, -R.T @ t)


def _check_transform(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"T_ned_cam: expected a finite 4x4 transform, got shape {T.shape}")
    R = T[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > 1e-6 or np.linalg.det(R) < 0:
        raise ValueError(f"T_ned_cam: rotation is not proper orthonormal (|R^T R - I| = {err:.2e})")
    return T


class CameraRenderer:
    """Renders a :class:`World` through a :class:`CameraSpec`; safe to call from any thread
    (it holds ``world.lock`` while PyBullet renders)."""

    def __init__(self, world: World, spec: CameraSpec) -> None:
        self.world = world
        self.spec = spec
        self.intrinsics = spec.intrinsics
        self._proj = tuple(
            projection_matrix(self.intrinsics, spec.near_m, spec.far_m).T.reshape(-1).tolist()
        )
        light = world.light
        self._light_kwargs = dict(
            lightDirection=light.direction_enu.tolist(),
            lightColor=list(light.color_rgb),
            lightDistance=light.distance_m,
            lightAmbientCoeff=light.ambient,
            lightDiffuseCoeff=light.diffuse,
            lightSpecularCoeff=light.specular,
            shadow=1 if spec.shadows else 0,
        )

    def render(self, T_ned_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rgb uint8 HxWx3, depth_m float32 HxW along the optical axis) at this camera pose."""
        T = _check_transform(T_ned_cam)
        view = tuple(view_matrix(T).T.reshape(-1).tolist())  # PyBullet wants column-major
        W, H = self.spec.width, self.spec.height
        with self.world.lock:
            _, _, rgba, zbuf, _ = pb.getCameraImage(
                W,
                H,
                viewMatrix=view,
                projectionMatrix=self._proj,
                renderer=pb.ER_TINY_RENDERER,
                flags=pb.ER_NO_SEGMENTATION_MASK,
                physicsClientId=self.world.client_id,
                **self._light_kwargs,
            )
        rgb = np.ascontiguousarray(np.asarray(rgba, dtype=np.uint8).reshape(H, W, 4)[:, :, :3])
        d = np.asarray(zbuf, dtype=np.float64).reshape(H, W)
        n, f = self.spec.near_m, self.spec.far_m
        depth = (f * n / (f - (f - n) * d)).astype(np.float32)
        return rgb, depth

    def render_frame(
        self, T_ned_cam: np.ndarray, stamp_s: float, index: int = 0, *, with_depth: bool = True
    ) -> Frame:
        """A :class:`Frame` with the true pose (ned -> camera) and, optionally, depth."""
        rgb, depth = self.render(T_ned_cam)
        return Frame(
            rgb=rgb,
            stamp_s=float(stamp_s),
            intrinsics=self.intrinsics,
            index=int(index),
            pose_true=pose_from_T(T_ned_cam),
            depth_m=depth if with_depth else None,
        )
