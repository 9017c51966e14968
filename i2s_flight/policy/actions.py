"""Actions of the Pose-Diffusion policy: camera motions between the frames of a
demonstration, and the twist that flies one (pure numpy; no torch).

The action of frame ``k`` is the motion to frame ``k + 1`` in camera ``k``'s own frame
(OpenCV optical axes: x right, y down, z forward): translation (m) then rotation vector
(rad). ``camera6`` keeps all six entries; ``camera4`` the four a multirotor flies (x, y, z
and the rotation about the camera's y axis: its yaw when the camera is level).
"""

from __future__ import annotations

import cv2
import numpy as np

#: Action space name -> which entries of the camera motion (tx, ty, tz, rx, ry, rz) it keeps.
ACTION_SPACES: dict[str, tuple[int, ...]] = {
    "camera6": (0, 1, 2, 3, 4, 5),
    "camera4": (0, 1, 2, 4),
}


def relative_motion(T_w_a: np.ndarray, T_w_b: np.ndarray) -> np.ndarray:
    """The motion from pose a to pose b in a's frame: (t_a_b (3, m), rotvec of R_a_b (3, rad))."""
    T_a_b = np.linalg.inv(np.asarray(T_w_a, dtype=np.float64)) @ np.asarray(T_w_b, np.float64)
    rotvec, _ = cv2.Rodrigues(np.ascontiguousarray(T_a_b[:3, :3]))
    return np.concatenate([T_a_b[:3, 3], rotvec.reshape(3)])


def episode_actions(T_w_cam: np.ndarray, action_space: str, horizon: int = 1) -> np.ndarray:
    """(N, horizon, D) actions of a path of N camera poses: step i of frame k is the motion
    from frame k + i to k + i + 1 in frame k + i's camera frame; zero past the last frame."""
    T = np.asarray(T_w_cam, dtype=np.float64)
    if T.ndim != 3 or T.shape[1:] != (4, 4) or len(T) < 2 or not np.all(np.isfinite(T)):
        raise ValueError(f"episode_actions: expected (N >= 2, 4, 4) finite poses, got {T.shape}")
    keep = action_indices(action_space)
    steps = np.zeros((len(T), 6))
    for k in range(len(T) - 1):
        steps[k] = relative_motion(T[k], T[k + 1])
    out = np.zeros((len(T), horizon, len(keep)))
    for k in range(len(T)):
        for i in range(horizon):
            if k + i < len(T):
                out[k, i] = steps[k + i][list(keep)]
    return out


def camera_motion(action: np.ndarray, action_space: str) -> np.ndarray:
    """One action (D,) as the full camera motion (6,): (t_m, rotvec_rad), zeros elsewhere."""
    keep = action_indices(action_space)
    a = np.asarray(action, dtype=np.float64).reshape(-1)
    if a.shape != (len(keep),):
        raise ValueError(f"camera_motion: expected {len(keep)} values for {action_space}, got {a}")
    out = np.zeros(6)
    out[list(keep)] = a
    return out


def camera_twist_from_action(
    action: np.ndarray,
    action_space: str,
    step_time_s: float,
    max_speed_m_s: float,
    max_rate_rad_s: float,
) -> np.ndarray:
    """The camera twist (vx, vy, vz, wx, wy, wz) that makes an action's motion in
    ``step_time_s``, its speed and turn rate each scaled down to their caps."""
    if not (step_time_s > 0 and max_speed_m_s > 0 and max_rate_rad_s > 0):
        raise ValueError(
            f"camera_twist_from_action: step_time_s, max_speed_m_s, max_rate_rad_s must be > 0, "
            f"got {step_time_s}, {max_speed_m_s}, {max_rate_rad_s}"
        )
    motion = camera_motion(action, action_space)
    if not np.all(np.isfinite(motion)):
        raise ValueError(f"camera_twist_from_action: non-finite action {action}")
    v, w = motion[:3] / step_time_s, motion[3:] / step_time_s
    v *= min(1.0, max_speed_m_s / max(float(np.linalg.norm(v)), 1e-12))
    w *= min(1.0, max_rate_rad_s / max(float(np.linalg.norm(w)), 1e-12))
    return np.concatenate([v, w])


def action_indices(name: str) -> tuple[int, ...]:
    """Which entries of the camera motion an action space keeps; ValueError naming the known."""
    if name not in ACTION_SPACES:
        raise ValueError(f"action_space: expected one of {list(ACTION_SPACES)}, got {name!r}")
    return ACTION_SPACES[name]
