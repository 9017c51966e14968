"""The pymavlink backend's dialects: what PX4 and ArduCopter need on the wire.

Where PX4 and ArduPilot differ (:class:`Dialect`):

=====================  =======================================  ===============================
                       PX4                                      ArduCopter
=====================  =======================================  ===============================
offboard mode          OFFBOARD (DO_SET_MODE main 6)            GUIDED (4)
hold                   AUTO.LOITER "HOLD" (main 4, sub 3)       LOITER (5)
takeoff                MIS_TAKEOFF_ALT param, NAV_TAKEOFF NaN   GUIDED, NAV_TAKEOFF param7 = alt
setpoint frame         BODY_NED (8)                             BODY_OFFSET_NED (9)
unused command params  NaN                                      0
=====================  =======================================  ===============================

Both take SET_POSITION_TARGET_LOCAL_NED with type_mask 0x5C7: velocity and yaw rate,
position, acceleration and yaw ignored. A yaw rate of 0 holds the heading (masking the
yaw rate as well would let ArduCopter turn toward the direction of travel).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Literal

from pymavlink.dialects.v20 import ardupilotmega as m2

from i2s_flight.autopilot import modes

# Sensor bits wait_ready requires healthy when present and enabled (MAV_SYS_STATUS_SENSOR).
READY_SENSORS = {
    m2.MAV_SYS_STATUS_SENSOR_3D_GYRO: "gyro",
    m2.MAV_SYS_STATUS_SENSOR_3D_ACCEL: "accel",
    m2.MAV_SYS_STATUS_SENSOR_3D_MAG: "mag",
    m2.MAV_SYS_STATUS_SENSOR_GPS: "gps",
    m2.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW: "optical flow",
    m2.MAV_SYS_STATUS_SENSOR_VISION_POSITION: "vision position",
}
# Not the pre-arm check: PX4 reports it only in ``health`` and both fail it for seconds
# after a cold boot (issue 16 #2); ``arm`` asks again while the answer is "not yet", on
# the flight's clock (in deterministic lockstep, sim time moves only once the flight runs).


# What the reader hands to the loop; PX4 at 4x sim speed sends ~1000 messages a second.
HANDLED = frozenset(
    {
        "HEARTBEAT",
        "LOCAL_POSITION_NED",
        "ATTITUDE_QUATERNION",
        "ATTITUDE",
        "EXTENDED_SYS_STATE",
        "SYS_STATUS",
        "HOME_POSITION",
        "COMMAND_ACK",
        "PARAM_VALUE",
        "STATUSTEXT",
    }
)


@dataclass(frozen=True)
class Dialect:
    """What one autopilot family needs on the wire; see the table in the module doc."""

    name: Literal["px4", "ardupilot"]
    autopilot_id: int  # HEARTBEAT.autopilot
    unused_param: float
    offboard_mode: str
    hold_mode: str
    setpoint_frame: int
    mode_name: Callable[[int], str]  # HEARTBEAT.custom_mode -> name
    set_mode: Mapping[str, tuple[int, int]]  # name -> DO_SET_MODE (param2, param3)
    takeoff_alt_param: str | None  # PX4: the climb target is a parameter
    takeoff_mode: str | None  # ArduPilot: takeoff only in GUIDED
    message_rates_hz: Mapping[int, float]  # SET_MESSAGE_INTERVAL at connect
    # Arming: the mode to be in first (ArduCopter refuses to arm in LAND, where every
    # mission ends: "Arm: LAND mode not armable"), the modes that must be left first
    # (PX4 refuses LAND and RTL, and OFFBOARD without a setpoint stream), and the answers
    # that mean "not yet" (pre-arm checks).
    arm_mode: str | None
    not_armable: frozenset[str]
    arm_not_yet: frozenset[int]

    def set_mode_params(self, mode: str) -> tuple[int, int]:
        try:
            return self.set_mode[mode]
        except KeyError:
            raise ValueError(
                f"{self.name}: cannot set mode {mode!r}; known: {', '.join(sorted(self.set_mode))}"
            ) from None


PX4 = Dialect(
    name="px4",
    autopilot_id=m2.MAV_AUTOPILOT_PX4,
    unused_param=math.nan,
    offboard_mode="OFFBOARD",
    hold_mode="HOLD",
    setpoint_frame=m2.MAV_FRAME_BODY_NED,
    mode_name=modes.px4_mode_name,
    set_mode=modes.PX4_SET_MODE,
    takeoff_alt_param="MIS_TAKEOFF_ALT",
    takeoff_mode=None,
    arm_mode=None,
    # OFFBOARD too: disarmed, PX4 returns to the last mode the user chose, so an offboard
    # flight that ended in a failsafe landing waits in OFFBOARD with no stream to arm in.
    not_armable=frozenset({"LAND", "RTL", "OFFBOARD"}),
    # "Arming denied: Resolve system health failures first" for ~4.3 s after a cold boot.
    arm_not_yet=frozenset({m2.MAV_RESULT_TEMPORARILY_REJECTED}),
    # PX4 streams the rest by default on the onboard link; MAVSDK asks for this one too.
    message_rates_hz={m2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0},
)
ARDUPILOT = Dialect(
    name="ardupilot",
    autopilot_id=m2.MAV_AUTOPILOT_ARDUPILOTMEGA,
    unused_param=0.0,
    offboard_mode="GUIDED",
    hold_mode="LOITER",
    setpoint_frame=m2.MAV_FRAME_BODY_OFFSET_NED,
    mode_name=modes.arducopter_mode_name,
    set_mode={name: (number, 0) for name, number in modes.ARDUCOPTER_NUMBER.items()},
    takeoff_alt_param=None,
    takeoff_mode="GUIDED",
    arm_mode="GUIDED",
    not_armable=frozenset(),
    # ArduCopter answers FAILED with "PreArm: ..."/"Arm: ..." texts until its checks pass.
    arm_not_yet=frozenset({m2.MAV_RESULT_FAILED, m2.MAV_RESULT_TEMPORARILY_REJECTED}),
    message_rates_hz={
        m2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
        m2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 30.0,
        m2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
        m2.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    },
)
DIALECTS: Mapping[str, Dialect] = {"px4": PX4, "ardupilot": ARDUPILOT}
BY_AUTOPILOT_ID = {d.autopilot_id: d for d in DIALECTS.values()}


def command_name(command: int) -> str:
    entry = m2.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD {command}"


def result_name(result: int) -> str:
    entry = m2.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT {result}"
