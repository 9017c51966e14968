"""Pose algebra for the arm side (pure numpy): look-at rotations, slerp, the pose error
the success test uses, and the 16-float row-major wire form of a 4x4 transform.

Conventions as in :mod:`i2s_flight.frames`: ``T_a_b`` maps b coordinates into a,
quaternions are (w, x, y, z). Cameras use the OpenCV optical axes (x right, y down,
z forward).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from i2s_flight.frames import make_transform, matrix_to_quat, quat_to_matrix
from i2s_flight.frames import matrix_to_rotvec as matrix_to_rotvec  # re-exported
from i2s_flight.frames import quat_distance as quat_distance  # re-exported
from i2s_flight.frames import rotvec_to_matrix as rotvec_to_matrix  # re-exported
from i2s_flight.frames import slerp as slerp  # re-exported
from i2s_flight.frames import yaw_matrix as yaw_matrix  # re-exported


def check_transform(T: np.ndarray, name: str = "T") -> np.ndarray:
    """``T`` as a float 4x4 rigid transform; ValueError naming ``name`` otherwise."""
    a = np.asarray(T, dtype=np.float64)
    if a.shape != (4, 4) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: expected a finite 4x4 transform, got shape {a.shape}")
    R = a[:3, :3]
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > 1e-6 or np.linalg.det(R) < 0 or np.abs(a[3] - [0, 0, 0, 1]).max() > 1e-9:
        raise ValueError(f"{name}: not a proper rigid transform (|R^T R - I| = {err:.2e})")
    return a


def T_to_list(T: np.ndarray) -> list[float]:
    """16 floats, row-major (the JSON form in the Zenoh contract)."""
    return [float(v) for v in np.asarray(T, dtype=np.float64).reshape(16)]


def T_from_list(values: Sequence[float], name: str = "T") -> np.ndarray:
    """Inverse of :func:`T_to_list`; ValueError naming ``name`` on a bad value."""
    a = np.asarray(list(values), dtype=np.float64)
    if a.shape != (16,):
        raise ValueError(f"{name}: expected 16 floats (row-major 4x4), got {a.size}")
    return check_transform(a.reshape(4, 4), name)


def look_at(p_cam_m: np.ndarray, p_target_m: np.ndarray, down_hint: np.ndarray) -> np.ndarray:
    """``T_base_cam`` at ``p_cam_m`` with the optical axis (z) through ``p_target_m`` and
    the image's down (y) as close to ``down_hint`` as the axis allows."""
    p = np.asarray(p_cam_m, dtype=np.float64).reshape(3)
    z = np.asarray(p_target_m, dtype=np.float64).reshape(3) - p
    if np.linalg.norm(z) < 1e-9:
        raise ValueError("look_at: camera and target coincide")
    z /= np.linalg.norm(z)
    d = np.asarray(down_hint, dtype=np.float64).reshape(3)
    y = d - (d @ z) * z
    if np.linalg.norm(y) < 1e-6:
        raise ValueError(f"look_at: down_hint {d} is parallel to the optical axis {z}")
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return make_transform(np.column_stack([x, y, z]), p)


def yaw_axes(yaw_rad: float) -> tuple[np.ndarray, np.ndarray]:
    """The (x, y) axes of a body turned ``yaw_rad`` about z, in the base frame."""
    R = yaw_matrix(yaw_rad)
    return R[:, 0].copy(), R[:, 1].copy()


def interpolate_pose(T0: np.ndarray, T1: np.ndarray, fraction: float) -> np.ndarray:
    """Position lerp and orientation slerp between two transforms."""
    f = float(fraction)
    p = (1.0 - f) * T0[:3, 3] + f * T1[:3, 3]
    q = slerp(matrix_to_quat(T0[:3, :3]), matrix_to_quat(T1[:3, :3]), f)
    return make_transform(quat_to_matrix(q), p)


def pose_error(T_base_cam: np.ndarray, T_base_cam_goal: np.ndarray) -> tuple[float, float]:
    """(linear error in metres, quaternion-difference norm) between two camera poses."""
    lin = float(np.linalg.norm(T_base_cam[:3, 3] - T_base_cam_goal[:3, 3]))
    rot = quat_distance(matrix_to_quat(T_base_cam[:3, :3]), matrix_to_quat(T_base_cam_goal[:3, :3]))
    return lin, rot
