"""The commander's vocabulary: flight modes, MAVLink's landed states, results and
severities (as IntEnums of the same numbers), and the :class:`FlightProfile` of each
autopilot family: every place where PX4 and ArduCopter behave differently, as data.

No logic: :mod:`sitl.commander` reads a profile, :mod:`sitl.dialects` maps the modes to
each autopilot's custom-mode numbers.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum, IntEnum
from typing import Literal


class NavMode(Enum):
    """Flight modes; each dialect maps them to its own custom-mode numbers."""

    MANUAL = "manual"
    STABILIZED = "stabilized"
    ALTCTL = "altctl"
    POSCTL = "posctl"
    ACRO = "acro"
    HOLD = "hold"
    TAKEOFF = "takeoff"
    LAND = "land"
    RTL = "rtl"
    OFFBOARD = "offboard"
    BRAKE = "brake"  # ArduCopter only: stop and hold position (mode 17)
    # Aliases: ArduPilot's names for the same behaviour.
    LOITER = "hold"
    GUIDED = "offboard"


MANUAL_MODES = frozenset(
    {NavMode.MANUAL, NavMode.STABILIZED, NavMode.ALTCTL, NavMode.POSCTL, NavMode.ACRO}
)


class LandedState(IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class CommandResult(IntEnum):
    """MAV_RESULT."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class Severity(IntEnum):
    """MAV_SEVERITY."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


@dataclass(frozen=True)
class FlightProfile:
    """How one autopilot family behaves where PX4 and ArduCopter differ."""

    name: str
    boot_mode: NavMode
    mode_after_takeoff: NavMode
    takeoff_modes: frozenset[NavMode] | None  # None: switch to TAKEOFF from any mode
    takeoff_needs_armed: bool
    takeoff_alt_is_minimum: bool  # PX4: a lower requested altitude is raised to MIS_TAKEOFF_ALT
    offboard_needs_stream: bool
    setpoints_only_in_offboard: bool
    offboard_can_take_off: bool
    yaw_when_unset: Literal["hold", "face_velocity"]
    manual_modes_on_ground: bool
    no_arm_modes: frozenset[NavMode]
    hold_after_disarm_in: frozenset[NavMode]
    # PX4: disarming returns to the last mode the user chose that allows arming
    # (UserModeIntention: LAND, RTL and TAKEOFF are never stored), not to Hold.
    user_mode_after_disarm: bool
    # PX4 v1.18 answers OFFBOARD without a live setpoint stream with ACCEPTED, stays in its
    # mode and says "Switching to Offboard is currently not available".
    offboard_unavailable: CommandResult
    disarm_at_touchdown_in: frozenset[NavMode]
    reject: CommandResult  # a refused mode change or takeoff
    deny: CommandResult  # a refused arm or disarm
    prearm_refusal: CommandResult  # ARM before the pre-arm checks pass (sitl/realism.py)
    no_arm_text: str  # the STATUSTEXT when arming in a mode that refuses it


PROFILES: Mapping[str, FlightProfile] = {
    "px4": FlightProfile(
        name="px4",
        boot_mode=NavMode.HOLD,
        mode_after_takeoff=NavMode.HOLD,
        takeoff_modes=None,
        takeoff_needs_armed=False,
        takeoff_alt_is_minimum=True,
        offboard_needs_stream=True,
        setpoints_only_in_offboard=False,
        offboard_can_take_off=True,
        yaw_when_unset="hold",
        manual_modes_on_ground=False,
        no_arm_modes=frozenset({NavMode.LAND, NavMode.RTL}),
        hold_after_disarm_in=frozenset(),
        user_mode_after_disarm=True,
        offboard_unavailable=CommandResult.ACCEPTED,
        disarm_at_touchdown_in=frozenset(),
        reject=CommandResult.TEMPORARILY_REJECTED,
        deny=CommandResult.DENIED,
        prearm_refusal=CommandResult.TEMPORARILY_REJECTED,
        no_arm_text="Arming denied: not possible in {mode}",
    ),
    "ardupilot": FlightProfile(
        name="ardupilot",
        boot_mode=NavMode.STABILIZED,
        mode_after_takeoff=NavMode.OFFBOARD,
        takeoff_modes=frozenset({NavMode.OFFBOARD}),
        takeoff_needs_armed=True,
        takeoff_alt_is_minimum=False,
        offboard_needs_stream=False,
        setpoints_only_in_offboard=True,
        offboard_can_take_off=False,
        yaw_when_unset="face_velocity",
        manual_modes_on_ground=True,
        no_arm_modes=frozenset({NavMode.LAND, NavMode.RTL, NavMode.BRAKE}),
        hold_after_disarm_in=frozenset(),
        user_mode_after_disarm=False,
        offboard_unavailable=CommandResult.FAILED,  # unused: GUIDED needs no stream
        disarm_at_touchdown_in=frozenset({NavMode.LAND, NavMode.RTL}),
        reject=CommandResult.FAILED,
        deny=CommandResult.FAILED,
        prearm_refusal=CommandResult.FAILED,
        no_arm_text="Arm: {mode} mode not armable",
    ),
}
