"""What a controller takes besides the two images, from the robot's own estimates.

The imagine-servo skill hands every controller the current frame and the subgoal. A
controller that declares more keyword inputs on its ``step`` (RTVS does) also gets, where the
robot knows them (the drone's autopilot does; the arm gives none):

- ``R_level_body``: the current roll/pitch, for the 4-DoF Jacobian;
- ``R_cur_goal``: the tilt of the subgoal's camera relative to the current one (a level
  view, or the tilt of the frame an edit was imagined from), which the 4 DoF cannot command;
- ``R_prev_cur`` and ``c_prev_in_cur_m``: the camera's rotation and the past camera centre
  between ``obs.previous`` and now, for de-rotated depth flow and depth from motion;
- ``q_now``: the velocity in the DoF, for a horizon that models the vehicle's lag.

``obs.previous`` is the frame ``depth_baseline_steps`` frames back (a controller attribute,
default 1: the last frame): more baseline, more parallax against the flow's noise.
No simulator state is used: only what a real drone's autopilot reports.

The camera's motion between frames is the attitude's rotation and the *velocity* estimate
integrated over the frames' stamps, not the difference of two reported positions: a real
EKF's position moves by its corrections (a GPS bias wandering at ~0.1 m/s, issue 16), as
fast as the servo flies, while its velocity stays smooth; depth from that motion would be
noise.
"""

from __future__ import annotations

import inspect
import math
from collections import deque
from typing import Any

import numpy as np

from i2s_flight.foresight.base import Subgoal
from i2s_flight.servo.attitude import camera_motion, goal_tilt_rotation
from i2s_flight.servo.base import Controller
from i2s_flight.types import Frame
from mission_skills.skill import RobotRuntime

EXTRA_INPUTS = ("R_level_body", "R_cur_goal", "R_prev_cur", "c_prev_in_cur_m", "q_now")


def subgoal_tilt(subgoal: Subgoal, R_level_body_at_input: np.ndarray | None) -> np.ndarray | None:
    """The roll/pitch of the subgoal's camera body: level for a rendered view, else that of
    the frame it was imagined from (an edit keeps the input's tilt); None when unknown."""
    if subgoal.level_view:
        return np.eye(3)
    return R_level_body_at_input


class ServoInputs:
    """Per subgoal: the frames seen so far and the controller's extra keyword inputs."""

    def __init__(
        self, controller: Controller, rt: RobotRuntime, R_level_body_goal: np.ndarray | None
    ) -> None:
        params = inspect.signature(controller.step).parameters
        self.accepts = frozenset(k for k in EXTRA_INPUTS if k in params)
        self.rt = rt
        self.R_level_body_goal = R_level_body_goal
        self.R_body_cam = np.asarray(rt.servo_dof().T_body_cam, dtype=np.float64)[:3, :3]
        baseline = int(getattr(controller, "depth_baseline_steps", 1))
        self._odo_p_ned_m: np.ndarray | None = None  # the body's dead-reckoned position
        self._odo_stamp_s = float("nan")
        self._past: deque[tuple[Frame, np.ndarray | None]] = deque(maxlen=max(1, baseline))

    def step(self, frame: Frame) -> tuple[Frame | None, dict[str, Any]]:
        """(the frame to use as ``obs.previous``, the keyword inputs) for ``frame``; then
        ``frame`` joins the past."""
        rt = self.rt
        kw: dict[str, Any] = {}
        previous, T_prev = self._past[0] if self._past else (None, None)
        T_cur = self._odometry_pose(frame) if self.accepts - {"R_level_body"} else None
        if "R_level_body" in self.accepts:
            R_lb = rt.servo_attitude()
            kw["R_level_body"] = R_lb
            goal = self.R_level_body_goal
            if "R_cur_goal" in self.accepts and R_lb is not None and goal is not None:
                kw["R_cur_goal"] = goal_tilt_rotation(R_lb, goal, self.R_body_cam)
        if T_cur is not None and T_prev is not None:
            R_prev_cur, c_prev = camera_motion(T_prev, T_cur)
            if "R_prev_cur" in self.accepts:
                kw["R_prev_cur"] = R_prev_cur
            if "c_prev_in_cur_m" in self.accepts:
                kw["c_prev_in_cur_m"] = c_prev
        if "q_now" in self.accepts:
            kw["q_now"] = rt.servo_velocity()
        self._past.append((frame, T_cur))
        return previous, kw

    def _odometry_pose(self, frame: Frame) -> np.ndarray | None:
        """T_ned_cam with the autopilot's attitude and a position dead-reckoned from its
        velocity since this subgoal's first frame; None without a pose or a velocity."""
        T_rep = self.rt.camera_pose()
        if T_rep is None:
            return None
        T_body_cam = np.asarray(self.rt.servo_dof().T_body_cam, dtype=np.float64)
        T_ned_body = T_rep @ np.linalg.inv(T_body_cam)
        q = self.rt.servo_velocity()
        stamp_s = float(frame.stamp_s)
        if self._odo_p_ned_m is None or q is None or not np.all(np.isfinite(q[:3])):
            self._odo_p_ned_m = T_ned_body[:3, 3].copy()  # (re)start from the reported one
        else:
            R = T_ned_body[:3, :3]
            c, s = R[0, 0], R[1, 0]
            n = math.hypot(c, s) or 1.0
            c, s = c / n, s / n  # the body's yaw: the level frame of servo_velocity
            v_level = np.asarray(q[:3], dtype=np.float64)
            v_ned = np.array(
                [c * v_level[0] - s * v_level[1], s * v_level[0] + c * v_level[1], v_level[2]]
            )
            dt = stamp_s - self._odo_stamp_s
            if math.isfinite(dt) and dt > 0.0:
                self._odo_p_ned_m = self._odo_p_ned_m + v_ned * dt
        self._odo_stamp_s = stamp_s
        T = T_ned_body.copy()
        T[:3, 3] = self._odo_p_ned_m
        return T @ T_body_cam
