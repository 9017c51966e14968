"""Where PX4 and ArduCopter differ on the wire, as small tables.

The endpoint (``mavlink_px4.py``) is written once; everything that depends on the
autopilot family is looked up here: the pymavlink dialect, HEARTBEAT ``autopilot``
and mode encoding, parameter encoding, which SET_POSITION_TARGET_LOCAL_NED frames are
accepted and how type_mask groups are read, and a few command conventions.

Sources: PX4 ``src/modules/mavlink/mavlink_receiver.cpp`` and ``px4_custom_mode.h``;
ArduCopter ``GCS_Mavlink.cpp`` and ``mode.h``; the MAVLink common message set.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from types import ModuleType

from pymavlink.dialects.v20 import ardupilotmega, common

from sitl.commander import NavMode

# MAV_MODE_FLAG bits.
CUSTOM_MODE_ENABLED = 1
AUTO_ENABLED = 4
GUIDED_ENABLED = 8
STABILIZE_ENABLED = 16
MANUAL_INPUT_ENABLED = 64
SAFETY_ARMED = 128


class Px4Modes:
    """PX4 ``custom_mode``: main mode in bits 16-23, sub mode in bits 24-31."""

    MAIN_SUB: Mapping[NavMode, tuple[int, int]] = {
        NavMode.MANUAL: (1, 0),
        NavMode.ALTCTL: (2, 0),
        NavMode.POSCTL: (3, 0),
        NavMode.TAKEOFF: (4, 2),
        NavMode.HOLD: (4, 3),
        NavMode.RTL: (4, 5),
        NavMode.LAND: (4, 6),
        NavMode.ACRO: (5, 0),
        NavMode.OFFBOARD: (6, 0),
        NavMode.STABILIZED: (7, 0),
    }
    _BY_MAIN_SUB = {v: k for k, v in MAIN_SUB.items()}
    MAIN_AUTO = 4
    # HEARTBEAT.base_mode as PX4 builds it (mavlink streams/HEARTBEAT.hpp) from the control
    # mode flags of each nav state (commander ModeUtil/control_mode.cpp): manual input ->
    # MANUAL_INPUT, attitude control -> STABILIZE, auto -> AUTO | GUIDED | STABILIZE.
    # OFFBOARD controls attitude (STABILIZE) unless its setpoints are body rates; armed
    # with velocity setpoints that is 0x91, as the real v1.18 reported.
    BASE_FLAGS: Mapping[NavMode, int] = {
        NavMode.MANUAL: MANUAL_INPUT_ENABLED | STABILIZE_ENABLED,
        NavMode.STABILIZED: MANUAL_INPUT_ENABLED | STABILIZE_ENABLED,
        NavMode.ALTCTL: MANUAL_INPUT_ENABLED | STABILIZE_ENABLED,
        NavMode.POSCTL: MANUAL_INPUT_ENABLED | STABILIZE_ENABLED,
        NavMode.ACRO: MANUAL_INPUT_ENABLED,
        NavMode.OFFBOARD: STABILIZE_ENABLED,
    }

    def encode(self, mode: NavMode) -> int:
        main, sub = self.MAIN_SUB[mode]
        return (main << 16) | (sub << 24)

    def base_flags(self, mode: NavMode, body_rates: bool = False) -> int:
        """Without CUSTOM_MODE_ENABLED and SAFETY_ARMED (the caller adds them);
        ``body_rates``: OFFBOARD flown on body-rate setpoints (no attitude control)."""
        if mode is NavMode.OFFBOARD and body_rates:
            return 0
        return self.BASE_FLAGS.get(mode, AUTO_ENABLED | GUIDED_ENABLED | STABILIZE_ENABLED)

    def decode(self, main: int, sub: int) -> NavMode | None:
        """DO_SET_MODE param2/param3; non-AUTO main modes ignore the sub mode."""
        if main != self.MAIN_AUTO:
            sub = 0
        return self._BY_MAIN_SUB.get((main, sub))

    def decode_custom(self, custom_mode: int) -> NavMode | None:
        return self.decode((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)

    def label(self, main: int, sub: int) -> str:
        mode = self.decode(main, sub)
        return mode.name if mode else f"main {main} sub {sub}"


class ArduCopterModes:
    """ArduCopter ``custom_mode``: plain mode numbers (``mode.h``)."""

    NUMBERS: Mapping[NavMode, int] = {
        NavMode.STABILIZED: 0,
        NavMode.ACRO: 1,
        NavMode.ALTCTL: 2,  # ALT_HOLD
        NavMode.OFFBOARD: 4,  # GUIDED
        NavMode.HOLD: 5,  # LOITER
        NavMode.RTL: 6,
        NavMode.LAND: 9,
        NavMode.POSCTL: 16,  # POSHOLD
        NavMode.BRAKE: 17,
    }
    _BY_NUMBER = {v: k for k, v in NUMBERS.items()}
    ENCODE_ONLY: Mapping[NavMode, int] = {
        NavMode.TAKEOFF: 4,
        NavMode.MANUAL: 0,
    }  # a GUIDED takeoff shows GUIDED
    # The modes that run the horizontal position controller (GCS_MAVLINK_Copter::base_mode:
    # GUIDED_ENABLED while ``pos_control->is_active_NE()``); a real ArduCopter reported 89
    # (GUIDED_ENABLED set) in LAND disarmed, so it is the mode's, armed or not.
    POSITION_CONTROLLED = frozenset(
        {
            NavMode.OFFBOARD,
            NavMode.HOLD,
            NavMode.RTL,
            NavMode.LAND,
            NavMode.TAKEOFF,
            NavMode.BRAKE,
            NavMode.POSCTL,
        }
    )

    def encode(self, mode: NavMode) -> int:
        return self.NUMBERS.get(mode, self.ENCODE_ONLY.get(mode, 0))

    def base_flags(self, mode: NavMode) -> int:
        """ArduCopter: STABILIZE_ENABLED and MANUAL_INPUT_ENABLED in every mode, plus
        GUIDED_ENABLED under position control (81 STABILIZE disarmed, 209 armed, 217
        GUIDED armed, 89 LAND disarmed, with CUSTOM_MODE_ENABLED and SAFETY_ARMED)."""
        guided = GUIDED_ENABLED if mode in self.POSITION_CONTROLLED else 0
        return STABILIZE_ENABLED | MANUAL_INPUT_ENABLED | guided

    def decode(self, main: int, sub: int) -> NavMode | None:
        return self._BY_NUMBER.get(main)

    def decode_custom(self, custom_mode: int) -> NavMode | None:
        return self._BY_NUMBER.get(custom_mode)

    def label(self, main: int, sub: int) -> str:
        mode = self.decode(main, sub)
        return mode.name if mode else f"mode {main}"


@dataclass(frozen=True)
class SetpointFrame:
    """How one MAV_FRAME of SET_POSITION_TARGET_LOCAL_NED is read."""

    rotate_by_yaw: bool  # velocity/acceleration (and offset positions) rotate by the current yaw
    position_offset: bool  # position is relative to the vehicle
    yaw_relative: bool = False  # yaw is relative to the current heading


LOCAL_NED = SetpointFrame(rotate_by_yaw=False, position_offset=False)

PX4_FRAMES: Mapping[int, SetpointFrame] = {
    common.MAV_FRAME_LOCAL_NED: LOCAL_NED,
    # MAVLink: BODY_NED positions are LOCAL_NED; velocities are body, rotated by yaw only.
    common.MAV_FRAME_BODY_NED: SetpointFrame(rotate_by_yaw=True, position_offset=False),
}
ARDUPILOT_FRAMES: Mapping[int, SetpointFrame] = {
    common.MAV_FRAME_LOCAL_NED: LOCAL_NED,
    common.MAV_FRAME_LOCAL_OFFSET_NED: SetpointFrame(rotate_by_yaw=False, position_offset=True),
    common.MAV_FRAME_BODY_NED: SetpointFrame(rotate_by_yaw=True, position_offset=True),
    common.MAV_FRAME_BODY_OFFSET_NED: SetpointFrame(
        rotate_by_yaw=True, position_offset=True, yaw_relative=True
    ),
}

_CAPS_COMMON = (
    common.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | common.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | common.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | common.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
    | common.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | common.MAV_PROTOCOL_CAPABILITY_MAVLINK2
)


def _version(major: int, minor: int, patch: int, release: int = 255) -> int:
    return (major << 24) | (minor << 16) | (patch << 8) | release


@dataclass(frozen=True)
class Dialect:
    name: str
    mav_autopilot: int
    mavlink: ModuleType
    modes: Px4Modes | ArduCopterModes
    param_bytewise: bool
    frames: Mapping[int, SetpointFrame]
    mask_group_any_bit: bool  # ArduPilot: one ignore bit ignores the whole group
    velocity_all_or_nothing: bool  # PX4: a partial velocity mask is rejected
    takeoff_alt_amsl: bool  # NAV_TAKEOFF param7: PX4 AMSL (NaN: default), ArduPilot above home
    force_magic: tuple[int, ...]  # ARM_DISARM param2 values that force
    ack_set_mode_message: bool  # answer SET_MODE (11) with a COMMAND_ACK
    capabilities: int
    flight_sw_version: int

    def takeoff_alt_m(self, param7: float, home_amsl_m: float) -> float | None:
        """Takeoff altitude above home from NAV_TAKEOFF param7; None: the autopilot's default."""
        if not math.isfinite(param7):
            return None
        return param7 - home_amsl_m if self.takeoff_alt_amsl else param7


PX4 = Dialect(
    name="px4",
    mav_autopilot=common.MAV_AUTOPILOT_PX4,
    mavlink=common,
    modes=Px4Modes(),
    param_bytewise=True,
    frames=PX4_FRAMES,
    mask_group_any_bit=False,
    velocity_all_or_nothing=True,
    takeoff_alt_amsl=True,
    force_magic=(21196,),
    ack_set_mode_message=False,
    capabilities=_CAPS_COMMON | common.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE,
    flight_sw_version=_version(1, 15, 0),
)

ARDUPILOT = Dialect(
    name="ardupilot",
    mav_autopilot=common.MAV_AUTOPILOT_ARDUPILOTMEGA,
    mavlink=ardupilotmega,
    modes=ArduCopterModes(),
    param_bytewise=False,
    frames=ARDUPILOT_FRAMES,
    mask_group_any_bit=True,
    velocity_all_or_nothing=False,
    takeoff_alt_amsl=False,
    force_magic=(2989, 21196),
    # ArduPilot stopped acknowledging the SET_MODE message in 2020 (ardupilot#14452: a
    # COMMAND_ACK for id 11, which is no command): clients read the mode from HEARTBEAT.
    # COMMAND_LONG DO_SET_MODE is acknowledged, as every command.
    ack_set_mode_message=False,
    capabilities=_CAPS_COMMON | common.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST,
    flight_sw_version=_version(4, 5, 0),
)

DIALECTS: Mapping[str, Dialect] = {"px4": PX4, "ardupilot": ARDUPILOT}


def dialect_for(autopilot: str) -> Dialect:
    try:
        return DIALECTS[autopilot]
    except KeyError:
        raise ValueError(
            f"unknown autopilot {autopilot!r}; expected one of {sorted(DIALECTS)}"
        ) from None
