"""The geometry of the ``reach_warp`` foresight: an arm's subgoal is the wrist view warped
by the homography of the next camera motion and the target's plane.

The door's warp editor (:mod:`~i2s_flight.foresight.warp_geometry`) moves a level camera;
an arm's wrist camera moves in all six degrees of freedom toward a pre-grasp pose that
looks at the target from a task's standoff. So the editor predicts seven numbers
(:class:`ReachParams`), all in the CURRENT camera's frame (OpenCV axes: x right, y down,
z forward):

- ``t_m``: the pre-grasp camera's position (metres);
- ``rotvec_rad``: its orientation as a rotation vector (axis times angle);
- ``standoff_m``: the depth of the target's point in the pre-grasp view (the task's
  standoff, 15-16 cm; the plane of the warp).

The next subgoal pose is a step of at most ``step_m`` and ``step_rad`` along the straight
path to the pre-grasp pose (position lerped, orientation slerped, as the expert and the
privileged oracle move, :mod:`manipulation.expert`). The plane is the one through the
target's point facing the pre-grasp camera (``z = standoff`` in its frame); its
homography maps a pixel of the next view to the current one,
``x_cur ~ K (R + t n^T / d) K^-1 x_next`` (``R``, ``t``: the next camera in the current
one; ``n``, ``d``: the plane in the next camera's frame), for any intrinsics, so a model
trained at 64 px edits the 96 px frame.

Core: numpy and OpenCV only (rotation vectors through ``cv2.Rodrigues``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from i2s_flight.frames import invert_transform

#: The order of the seven numbers in arrays and in the model's output.
PARAM_NAMES = ("tx_m", "ty_m", "tz_m", "rx_rad", "ry_rad", "rz_rad", "standoff_m")
MIN_PLANE_DEPTH_M = 0.03  # the plane is never put closer than this (a degenerate warp)


#: How many numbers of the arm's own wrist-camera pose a model that reads it takes.
POSE_INPUTS = 12


def pose_vector(T_base_cam: np.ndarray) -> np.ndarray:
    """The arm's wrist-camera pose as the network reads it: ``R_base_cam`` row-major, then
    ``p_base_cam_m`` (N x 4 x 4 -> N x 12, float32)."""
    T = np.asarray(T_base_cam, dtype=np.float32).reshape(-1, 4, 4)
    return np.concatenate([T[:, :3, :3].reshape(-1, 9), T[:, :3, 3]], axis=1)


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    R, _ = cv2.Rodrigues(np.asarray(rotvec, dtype=np.float64).reshape(3, 1))
    return np.asarray(R, dtype=np.float64)


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    v, _ = cv2.Rodrigues(np.asarray(R, dtype=np.float64))
    return np.asarray(v, dtype=np.float64).reshape(3)


@dataclass(frozen=True)
class ReachParams:
    t_m: np.ndarray  # (3,) the pre-grasp camera's position in the current camera frame
    rotvec_rad: np.ndarray  # (3,) its orientation in the current camera frame
    standoff_m: float

    def to_array(self) -> np.ndarray:
        return np.array([*self.t_m, *self.rotvec_rad, self.standoff_m], dtype=np.float64)

    @classmethod
    def from_array(cls, a: np.ndarray) -> ReachParams:
        a = np.asarray(a, dtype=np.float64).reshape(7)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"ReachParams: non-finite numbers {a.tolist()}")
        return cls(a[:3].copy(), a[3:6].copy(), float(a[6]))

    @classmethod
    def between(
        cls, T_base_cam: np.ndarray, T_base_goal: np.ndarray, standoff_m: float
    ) -> ReachParams:
        """The numbers of the pre-grasp pose ``T_base_goal`` seen from ``T_base_cam``."""
        T_rel = invert_transform(np.asarray(T_base_cam, dtype=np.float64)) @ np.asarray(
            T_base_goal, dtype=np.float64
        )
        return cls(T_rel[:3, 3].copy(), matrix_to_rotvec(T_rel[:3, :3]), float(standoff_m))

    @property
    def distance_m(self) -> float:
        return float(np.linalg.norm(self.t_m))

    @property
    def angle_rad(self) -> float:
        return float(np.linalg.norm(self.rotvec_rad))

    def T_cur_goal(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = rotvec_to_matrix(self.rotvec_rad)
        T[:3, 3] = self.t_m
        return T

    def step_fraction(self, step_m: float, step_rad: float) -> float:
        """The share of the way to the pre-grasp pose that one step of at most ``step_m``
        and ``step_rad`` covers (1: the pre-grasp pose itself)."""
        f = 1.0
        if self.distance_m > step_m:
            f = min(f, step_m / self.distance_m)
        if self.angle_rad > step_rad:
            f = min(f, step_rad / self.angle_rad)
        return f

    def T_cur_next(self, fraction: float) -> np.ndarray:
        """The camera ``fraction`` of the straight way to the pre-grasp pose."""
        f = min(max(float(fraction), 0.0), 1.0)
        T = np.eye(4)
        T[:3, :3] = rotvec_to_matrix(self.rotvec_rad * f)
        T[:3, 3] = self.t_m * f
        return T


def subgoal_homography(params: ReachParams, fraction: float, K: np.ndarray) -> np.ndarray:
    """``H`` with ``x_current ~ H x_next`` (pixels) for the camera ``fraction`` of the way,
    for ``cv2.warpPerspective`` with ``WARP_INVERSE_MAP``."""
    T_cn = params.T_cur_next(fraction)
    T_gn = invert_transform(params.T_cur_goal()) @ T_cn  # the next camera in the goal's frame
    # The plane z = standoff of the goal frame, written in the next camera's frame.
    n_next = T_gn[:3, :3].T @ np.array([0.0, 0.0, 1.0])
    d_next = max(params.standoff_m - float(T_gn[2, 3]), MIN_PLANE_DEPTH_M)
    K = np.asarray(K, dtype=np.float64)
    R, t = T_cn[:3, :3], T_cn[:3, 3]
    return K @ (R + np.outer(t, n_next) / d_next) @ np.linalg.inv(K)


def warp_view(rgb: np.ndarray, params: ReachParams, fraction: float, K: np.ndarray) -> np.ndarray:
    """The current view warped to the camera ``fraction`` of the way (edges replicated
    where it sees past the current view's borders)."""
    h, w = rgb.shape[:2]
    return cv2.warpPerspective(
        rgb,
        subgoal_homography(params, fraction, K),
        (w, h),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REPLICATE,
    )


def rotation_error(rotvec_a: np.ndarray, rotvec_b: np.ndarray) -> float:
    """The angle (rad) between two orientations given as rotation vectors."""
    R = rotvec_to_matrix(rotvec_a).T @ rotvec_to_matrix(rotvec_b)
    return float(math.acos(max(-1.0, min(1.0, (float(np.trace(R)) - 1.0) / 2.0))))
