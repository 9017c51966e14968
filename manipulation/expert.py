"""The expert for reach tasks: a camera path from a start pose to the pre-grasp pose, and
the privileged pose-based servo (PBVS) twist that follows the true pose to it.

:class:`ExpertPath` lerps the position and slerps the orientation, so ``poses(n)`` are
evenly spaced in both (the start pose is backed off from the pre-grasp pose along its
view, so the straight segment stays clear of the scene). The oracle foresight renders
``render_at(path.pose_at(f))``; the reach datasets render ``path.poses(n)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manipulation.poses import check_transform, interpolate_pose, matrix_to_rotvec


@dataclass(frozen=True)
class ExpertPath:
    """Camera poses from ``T_base_cam_start`` (fraction 0) to ``T_base_cam_goal`` (1)."""

    T_base_cam_start: np.ndarray
    T_base_cam_goal: np.ndarray

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "T_base_cam_start", check_transform(self.T_base_cam_start, "T_base_cam_start")
        )
        object.__setattr__(
            self, "T_base_cam_goal", check_transform(self.T_base_cam_goal, "T_base_cam_goal")
        )

    @property
    def length_m(self) -> float:
        return float(np.linalg.norm(self.T_base_cam_goal[:3, 3] - self.T_base_cam_start[:3, 3]))

    def pose_at(self, fraction: float) -> np.ndarray:
        """``T_base_cam`` at ``fraction`` of the way (clipped to [0, 1])."""
        f = float(fraction)
        if not np.isfinite(f):
            raise ValueError(f"ExpertPath.pose_at: fraction must be finite, got {fraction}")
        return interpolate_pose(self.T_base_cam_start, self.T_base_cam_goal, min(max(f, 0.0), 1.0))

    def poses(self, n: int) -> list[np.ndarray]:
        """``n >= 2`` poses evenly spaced, the start first and the goal last."""
        if int(n) < 2:
            raise ValueError(f"ExpertPath.poses: n must be >= 2, got {n}")
        return [self.pose_at(k / (int(n) - 1)) for k in range(int(n))]


def pbvs_twist(
    T_base_cam: np.ndarray,
    T_base_cam_goal: np.ndarray,
    *,
    gain: float = 1.5,
    v_max_m_s: float = 0.15,
    w_max_rad_s: float = 0.6,
) -> np.ndarray:
    """The camera twist ``[v w]`` (cam frame) of position-based servoing with the true pose:
    ``v = gain t``, ``w = gain theta u`` of ``T_cam_goal``, each part scaled down to its
    limit. The camera origin then moves on the straight line to the goal position."""
    T = check_transform(T_base_cam, "T_base_cam")
    G = check_transform(T_base_cam_goal, "T_base_cam_goal")
    R = T[:3, :3]
    t_cam = R.T @ (G[:3, 3] - T[:3, 3])  # goal position, camera axes
    theta_u = matrix_to_rotvec(R.T @ G[:3, :3])
    v, w = gain * t_cam, gain * theta_u
    nv, nw = float(np.linalg.norm(v)), float(np.linalg.norm(w))
    if nv > v_max_m_s:
        v *= v_max_m_s / nv
    if nw > w_max_rad_s:
        w *= w_max_rad_s / nw
    return np.concatenate([v, w])
