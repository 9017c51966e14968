"""What a multirotor's tilt does to the images a servo compares, and how to take it out.

A multirotor tilts to accelerate (about 9 deg at 1.5 m/s^2) and its camera with it; a servo
cannot command that rotation in its 4 DoF. Measured in the door world (128 px, a goal
3 m ahead): a 0.5 deg pitch raises the photometric error to the goal by about 2,000, as much
as 6 cm of lateral offset, and the image shift of a tilt looks like a vertical translation, so
a controller that is not told the tilt servoes the vehicle up and down (+-0.1 m) while it
accelerates and brakes. With the attitude the autopilot reports, the target flow and the
error are taken as a camera with the goal's tilt would have seen them.

Pure functions; rotations are 3x3 matrices, ``R_a_b`` rotates vectors from frame b into a.
"""

from __future__ import annotations

import cv2
import numpy as np

from i2s_flight.frames import rotation_homography
from i2s_flight.types import Intrinsics


def check_rotation(name: str, R: np.ndarray | None) -> np.ndarray | None:
    """``R`` as a float 3x3 proper rotation (None stays None); ValueError naming ``name``."""
    if R is None:
        return None
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError(f"{name}: expected a finite 3x3 rotation matrix, got shape {R.shape}")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-5) or np.linalg.det(R) < 0:
        raise ValueError(f"{name}: not a proper rotation matrix (R^T R != I or det < 0)")
    return R


def goal_tilt_rotation(
    R_level_body_cur: np.ndarray, R_level_body_goal: np.ndarray, R_body_cam: np.ndarray
) -> np.ndarray:
    """``R_cur_goal`` restricted to the tilt: the rotation of a camera with the goal's roll
    and pitch (and the current heading) relative to the current camera. The heading between
    the two stays in the target flow: the servo commands it."""
    R_bc = np.asarray(R_body_cam, dtype=np.float64)
    return R_bc.T @ np.asarray(R_level_body_cur).T @ np.asarray(R_level_body_goal) @ R_bc


def camera_motion(
    T_ned_cam_prev: np.ndarray, T_ned_cam_cur: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(``R_prev_cur``, the previous camera centre in the current camera frame, m) between two
    camera poses (4x4, from the autopilot's attitude and position)."""
    Tp = np.asarray(T_ned_cam_prev, dtype=np.float64)
    Tc = np.asarray(T_ned_cam_cur, dtype=np.float64)
    R_prev_cur = Tp[:3, :3].T @ Tc[:3, :3]
    c_prev_in_cur = Tc[:3, :3].T @ (Tp[:3, 3] - Tc[:3, 3])
    return R_prev_cur, c_prev_in_cur


def levelled(rgb: np.ndarray, K: Intrinsics, R_cur_goal: np.ndarray) -> np.ndarray:
    """The current image re-projected to the goal camera's orientation (``R_cur_goal``): each
    pixel of the result is where ``K R_cur_goal K^-1`` lands in ``rgb``; the few pixels that
    fall outside take the nearest border pixel."""
    H = rotation_homography(K, R_cur_goal)
    h, w = rgb.shape[:2]
    return cv2.warpPerspective(
        rgb,
        H,
        (w, h),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )
