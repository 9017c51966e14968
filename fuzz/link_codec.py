"""Target ``link_codec``: a Zenoh payload through every decoder of the link and the arm.

The same bytes go to each decoder in turn (each refuses a wrong magic at once, so one
corpus serves them all): :func:`~i2s_flight.link.codec.decode_frame`, ``decode_pose``,
``decode_twist`` and on through the arm agent's twist path (``camera_twist``, then
``govern_twist``), ``decode_json``, the core's arm state
(:meth:`~i2s_flight.robot.arm_link.ArmTelemetry.from_json`) and the agent's gripper,
reset and lockstep-ack payloads (:mod:`manipulation.agent_link`).

Property: each returns a valid object (frames re-encode to the same bytes, every number
finite, a governed twist within the agent's limits) or raises
:class:`~i2s_flight.link.codec.PayloadError` with a message; never anything else.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from fuzz.targets import PropertyViolation
from i2s_flight.frames import make_transform
from i2s_flight.link.codec import (
    PayloadError,
    decode_frame,
    decode_json,
    decode_pose,
    decode_twist,
    encode_frame,
)
from i2s_flight.robot.arm_link import ArmTelemetry
from manipulation.agent_link import parse_ack, parse_gripper, parse_reset
from manipulation.agent_safety import AgentLimits, camera_twist, govern_twist

LIMITS = AgentLimits()
# The simulated xArm's camera mount (manipulation/xarm_sim.py T_TOOL_CAM) and a wrist
# camera in the middle of the workspace, looking down.
T_TOOL_CAM = make_transform(np.eye(3), np.array([0.07, 0.0, 0.10]))
T_BASE_CAM = make_transform(np.diag([1.0, -1.0, -1.0]), np.array([0.4, 0.0, 0.4]))


def _finite(what: str, *values: Any) -> None:
    for v in values:
        if not np.all(np.isfinite(np.asarray(v, dtype=np.float64))):
            raise PropertyViolation(f"{what}: a decoded value is not finite: {v!r}")


def _frame(data: bytes) -> None:
    frame = decode_frame(data)
    if frame.rgb.dtype != np.uint8 or frame.rgb.shape[2] != 3:
        raise PropertyViolation(f"frame: rgb {frame.rgb.dtype} {frame.rgb.shape}")
    _finite("frame", frame.stamp_s)
    # A pose's quaternion is normalised on decoding: the bytes may change, the frame not.
    again = decode_frame(encode_frame(frame))
    same = (
        np.array_equal(again.rgb, frame.rgb)
        and again.intrinsics == frame.intrinsics
        and (again.index, again.stamp_s) == (frame.index, frame.stamp_s)
        and (frame.depth_m is None) == (again.depth_m is None)
    )
    if not same:
        raise PropertyViolation("frame: encoding then decoding again changed the frame")


def _pose(data: bytes) -> None:
    pose = decode_pose(data)
    _finite("pose", pose.p_m, pose.q_wxyz)


def _twist(data: bytes) -> None:
    cmd = decode_twist(data)
    _finite("twist", cmd.v_m_s, cmd.w_rad_s, cmd.stamp_s)
    v_cam = camera_twist(cmd.frame, cmd.as_vector(), T_TOOL_CAM, T_BASE_CAM)
    applied = govern_twist(
        v_cam, age_wall_s=0.0, age_clock_s=0.0, dt_s=0.1, T_base_cam=T_BASE_CAM, limits=LIMITS
    )
    _finite("governed twist", applied.v_cam)
    lin, ang = np.linalg.norm(applied.v_cam[:3]), np.linalg.norm(applied.v_cam[3:])
    if lin > LIMITS.max_linear_m_s * (1 + 1e-9) or ang > LIMITS.max_angular_rad_s * (1 + 1e-9):
        raise PropertyViolation(f"governed twist over the limits: {applied.v_cam}")


def _arm_state(data: bytes) -> None:
    obj = decode_json(data, expect=dict)
    state = ArmTelemetry.from_json(obj)
    _finite("arm state", state.t_s, state.T_base_cam)


def _agent_payloads(data: bytes) -> None:
    for parse in (parse_gripper, parse_reset, parse_ack):
        try:
            parse(data)
        except PayloadError as e:
            if not str(e):
                raise PropertyViolation(f"{parse.__name__}: PayloadError without a message") from e


DECODERS: tuple[Callable[[bytes], None], ...] = (_frame, _pose, _twist, _arm_state, _agent_payloads)


def check(data: bytes) -> None:
    for decode in DECODERS:
        try:
            decode(data)
        except PayloadError as e:
            if not str(e):
                raise PropertyViolation(f"{decode.__name__}: PayloadError without a message") from e
