"""The controller's extra inputs from the robot's own estimates (mission_skills.servo_inputs)."""

from __future__ import annotations

from typing import Any

import numpy as np

from i2s_flight.foresight.base import LEVEL_VIEW, Subgoal
from i2s_flight.frames import CameraMount, euler_to_matrix
from i2s_flight.servo.base import CONTROLLERS
from i2s_flight.servo.dof import DofSpec
from i2s_flight.types import Frame, Intrinsics
from mission_skills.servo_inputs import ServoInputs, subgoal_tilt

K = Intrinsics.from_fov(32, 32, 90.0)


class _Drone:
    """What ServoInputs reads of a RobotRuntime: a drone pitched 3 deg, flying north at
    1 cm/s (the frames are 1 s apart)."""

    T_body_cam = CameraMount().T_body_cam

    def __init__(self) -> None:
        self.p_ned_m = np.zeros(3)
        self.R_level_body = euler_to_matrix(0.0, np.radians(3.0), 0.0)

    def servo_dof(self) -> DofSpec:
        return DofSpec.multirotor4(self.T_body_cam)

    def servo_attitude(self) -> np.ndarray:
        return self.R_level_body

    def camera_pose(self) -> np.ndarray:
        T = np.eye(4)
        T[:3, :3] = self.R_level_body
        T[:3, 3] = self.p_ned_m
        return T @ self.T_body_cam

    def servo_velocity(self) -> np.ndarray:
        return np.array([0.01, 0.0, 0.0, 0.0])


def _frame(i: int) -> Frame:
    return Frame(np.zeros((32, 32, 3), np.uint8), float(i), K, index=i)


def test_subgoal_tilt() -> None:
    rgb = np.zeros((4, 4, 3), np.uint8)
    tilt = euler_to_matrix(0.1, 0.0, 0.0)
    assert np.array_equal(
        subgoal_tilt(Subgoal(rgb, 0.0, "oracle", {LEVEL_VIEW: True}), tilt), np.eye(3)
    )
    assert subgoal_tilt(Subgoal(rgb, 0.0, "warp"), tilt) is tilt
    assert subgoal_tilt(Subgoal(rgb, 0.0, "warp"), None) is None


def test_rtvs_gets_tilt_motion_and_velocity_with_its_depth_baseline() -> None:
    drone = _Drone()
    rtvs = CONTROLLERS.create("rtvs", dof="multirotor4", depth_baseline_steps=3)
    inputs = ServoInputs(rtvs, drone, np.eye(3))  # type: ignore[arg-type]
    seen: list[tuple[Any, dict[str, Any]]] = []
    for i in range(5):
        drone.p_ned_m = np.array([0.01 * i, 0.0, 0.0])
        seen.append(inputs.step(_frame(i)))
    prev0, kw0 = seen[0]
    assert prev0 is None and "R_prev_cur" not in kw0 and "c_prev_in_cur_m" not in kw0
    # the level goal seen from a camera pitched 3 deg: a 3 deg rotation to take out
    R = kw0["R_cur_goal"]
    assert abs(np.degrees(np.arccos((np.trace(R) - 1) / 2)) - 3.0) < 1e-6
    assert np.allclose(kw0["q_now"], [0.01, 0, 0, 0])
    # from the fourth frame on, obs.previous is three frames back
    assert [p.index if p is not None else None for p, _ in seen] == [None, 0, 0, 0, 1]
    prev4, kw4 = seen[4]
    assert np.allclose(kw4["R_prev_cur"], np.eye(3))
    # the past camera 3 cm behind: in the camera frame (z forward, pitched 3 deg) mostly -z
    c = kw4["c_prev_in_cur_m"]
    assert abs(np.linalg.norm(c) - 0.03) < 1e-9
    assert c[2] < -0.029


def test_the_camera_motion_comes_from_the_velocity_not_the_estimates_corrections() -> None:
    """A real EKF's position jumps with its corrections (the strict shim's wanders at about
    0.1 m/s); the depth baseline must be the motion the velocity says, 1 cm a frame here."""
    drone = _Drone()
    rtvs = CONTROLLERS.create("rtvs", dof="multirotor4", depth_baseline_steps=1)
    inputs = ServoInputs(rtvs, drone, np.eye(3))  # type: ignore[arg-type]
    seen = []
    for i in range(3):
        drone.p_ned_m = np.array([0.01 * i, 0.2 * i, 0.0])  # + a 20 cm/frame sideways jump
        seen.append(inputs.step(_frame(i)))
    c = seen[2][1]["c_prev_in_cur_m"]
    assert abs(np.linalg.norm(c) - 0.01) < 1e-9, c


def test_a_controller_without_extras_gets_none() -> None:
    ibvs = CONTROLLERS.create("ibvs", dof="multirotor4")
    inputs = ServoInputs(ibvs, _Drone(), np.eye(3))  # type: ignore[arg-type]
    _, kw = inputs.step(_frame(0))
    assert set(kw) == {"R_level_body"}
    _, kw = inputs.step(_frame(1))
    assert set(kw) == {"R_level_body"}
