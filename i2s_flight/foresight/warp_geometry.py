"""The geometry of the ``warp`` foresight: a subgoal is the current view warped by the
homography of a camera motion and the scene's dominant plane.

The warp editor does not paint pixels: it predicts six numbers from the current view and
the prompt, and the subgoal is the current frame warped to where those numbers say the
camera should go next. Sharp by construction (every subgoal pixel is a pixel of the view,
resampled), cheap (one small network at 64 px, one ``cv2.warpPerspective``), and the
servo's flow sees exactly the motion the editor meant.

The six numbers (:class:`WarpParams`), all in the CURRENT camera's frame (OpenCV axes: x
right, y down, z forward) and horizontal, as a hovering multirotor's camera moves:

- ``t_m``: the next camera's position (right, down, forward), metres;
- ``dyaw_rad``: its heading change (positive: turning right);
- ``wall_heading_rad``: the current camera's heading relative to the normal of the wall
  ahead (0: looking straight at it; positive: looking to the right of the normal);
- ``wall_distance_m``: the current camera's distance to that wall's near face.

The homography of the plane ``n^T X = d`` (``n``, ``d`` in the NEXT camera's frame) maps a
pixel of the next view to the current view: ``x_cur ~ K (R + t n^T / d) K^-1 x_next``,
with ``R``, ``t`` the next camera's pose in the current one. :func:`subgoal_homography`
builds it for any intrinsics, so a model trained at 64 px edits the 256 px frame.

:func:`warp_target` is the training target: from a camera pose, the oracle's expert path
(:func:`~i2s_flight.foresight.oracle.expert_path`, replanned from that pose) and its first
waypoint ``spacing_m`` ahead, read as the six numbers. That is the memoryless version of
what the privileged oracle hands out, learnt from the view alone.

Core: numpy and OpenCV only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import cv2
import numpy as np

from i2s_flight.frames import invert_transform, wrap_angle

if TYPE_CHECKING:  # the oracle's module imports Zenoh; flying a warp model needs none
    from i2s_flight.foresight.oracle import DoorGeometry

#: The order of the six numbers in arrays and in the model's output.
PARAM_NAMES = ("tx_m", "ty_m", "tz_m", "dyaw_rad", "wall_heading_rad", "wall_distance_m")
MIN_WALL_DISTANCE_M = 0.2  # the plane is never put closer than this (a degenerate warp)


@dataclass(frozen=True)
class WarpParams:
    t_m: np.ndarray  # (3,) right, down, forward in the current camera frame
    dyaw_rad: float
    wall_heading_rad: float
    wall_distance_m: float

    def to_array(self) -> np.ndarray:
        return np.array(
            [*self.t_m, self.dyaw_rad, self.wall_heading_rad, self.wall_distance_m],
            dtype=np.float64,
        )

    @classmethod
    def from_array(cls, a: np.ndarray) -> WarpParams:
        a = np.asarray(a, dtype=np.float64).reshape(6)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"WarpParams: non-finite numbers {a.tolist()}")
        return cls(a[:3].copy(), float(a[3]), float(a[4]), float(a[5]))

    @property
    def motion_m(self) -> float:
        return float(np.linalg.norm(self.t_m))

    def scaled(self, fraction: float) -> WarpParams:
        """The same move cut to ``fraction`` of its translation and turn (the wall stays)."""
        return WarpParams(
            self.t_m * fraction,
            self.dyaw_rad * fraction,
            self.wall_heading_rad,
            self.wall_distance_m,
        )


def _yaw_rotation(dyaw_rad: float) -> np.ndarray:
    """The next camera's rotation in the current one for a heading change (level cameras:
    a turn about the camera's y axis, which points down; positive turns right)."""
    c, s = math.cos(dyaw_rad), math.sin(dyaw_rad)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def subgoal_homography(params: WarpParams, K: np.ndarray) -> np.ndarray:
    """``H`` with ``x_current ~ H x_next`` (pixels), for ``cv2.warpPerspective`` with
    ``WARP_INVERSE_MAP``."""
    R = _yaw_rotation(params.dyaw_rad)
    t = np.asarray(params.t_m, dtype=np.float64)
    h0 = params.wall_heading_rad
    # The wall normal (pointing into the wall) in the current camera frame, then the next.
    n_cur = np.array([-math.sin(h0), 0.0, math.cos(h0)])
    n_next = R.T @ n_cur
    d_next = max(params.wall_distance_m - float(n_cur @ t), MIN_WALL_DISTANCE_M)
    K = np.asarray(K, dtype=np.float64)
    return K @ (R + np.outer(t, n_next) / d_next) @ np.linalg.inv(K)


def warp_view(rgb: np.ndarray, params: WarpParams, K: np.ndarray) -> np.ndarray:
    """The current view warped to the next camera (edges replicated where it sees past
    the current view's borders)."""
    h, w = rgb.shape[:2]
    H = subgoal_homography(params, K)
    return cv2.warpPerspective(
        rgb,
        H,
        (w, h),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )


def wall_of(door: DoorGeometry, wall_thickness_m: float) -> tuple[np.ndarray, float]:
    """The door wall's near face as (unit normal pointing into the wall, offset along it)."""
    n = door.normal_ned
    return n, float(door.center_ned_m @ n) - wall_thickness_m / 2.0


def warp_target(
    T_ned_cam: np.ndarray,
    door: DoorGeometry,
    wall_thickness_m: float,
    *,
    spacing_m: float = 0.6,
    standoff_m: float = 1.0,
) -> WarpParams:
    """The training target at a camera pose (module docstring)."""
    from i2s_flight.foresight.oracle import expert_path

    T = np.asarray(T_ned_cam, dtype=np.float64)
    T_next = expert_path(T, door, spacing_m=spacing_m, standoff_m=standoff_m).waypoints[0]
    return warp_params_between(T, T_next, door, wall_thickness_m)


def warp_params_between(
    T_ned_cam: np.ndarray, T_next_ned_cam: np.ndarray, door: DoorGeometry, wall_thickness_m: float
) -> WarpParams:
    """The six numbers that take the camera at ``T_ned_cam`` to ``T_next_ned_cam``."""
    from i2s_flight.foresight.oracle import camera_heading_elevation

    T = np.asarray(T_ned_cam, dtype=np.float64)
    T_next = np.asarray(T_next_ned_cam, dtype=np.float64)
    T_rel = invert_transform(T) @ T_next
    h_cur, _ = camera_heading_elevation(T[:3, :3])
    h_next, _ = camera_heading_elevation(T_next[:3, :3])
    n, offset = wall_of(door, wall_thickness_m)
    normal_heading = math.atan2(n[1], n[0])
    return WarpParams(
        t_m=T_rel[:3, 3].copy(),
        dyaw_rad=wrap_angle(h_next - h_cur),
        wall_heading_rad=wrap_angle(h_cur - normal_heading),
        wall_distance_m=offset - float(T[:3, 3] @ n),
    )


def mirror(params: np.ndarray) -> np.ndarray:
    """The numbers of the left-right mirrored view (training augmentation): lateral
    motion, heading change and wall heading change sign."""
    a = np.array(params, dtype=np.float64, copy=True)
    a[..., 0] *= -1.0
    a[..., 3] *= -1.0
    a[..., 4] *= -1.0
    return a
