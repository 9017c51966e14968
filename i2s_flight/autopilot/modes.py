"""Flight-mode names on the wire: PX4 ``custom_mode`` and ArduCopter mode numbers.

Names follow the autopilot (and MAVSDK's ``FlightMode`` for PX4): PX4 AUTO.LOITER is
``HOLD``, AUTO.RTL is ``RTL``; ArduCopter keeps its own names (``GUIDED``, ``LOITER``).
Sources: PX4 ``src/modules/commander/px4_custom_mode.h``; ArduCopter: pymavlink's
``COPTER_MODE`` enum.
"""

from __future__ import annotations

from collections.abc import Mapping

from pymavlink.dialects.v20 import ardupilotmega as _ardupilotmega

PX4_MAIN_AUTO = 4
PX4_MAIN: Mapping[int, str] = {
    1: "MANUAL",
    2: "ALTCTL",
    3: "POSCTL",
    5: "ACRO",
    6: "OFFBOARD",
    7: "STABILIZED",
    8: "RATTITUDE",
}
PX4_AUTO_SUB: Mapping[int, str] = {
    1: "READY",
    2: "TAKEOFF",
    3: "HOLD",
    4: "MISSION",
    5: "RTL",
    6: "LAND",
    8: "FOLLOW_ME",
    9: "PRECLAND",
}
#: DO_SET_MODE (param2 main, param3 sub) for the PX4 modes a companion asks for.
PX4_SET_MODE: Mapping[str, tuple[int, int]] = {
    "OFFBOARD": (6, 0),
    "HOLD": (PX4_MAIN_AUTO, 3),
    "TAKEOFF": (PX4_MAIN_AUTO, 2),
    "LAND": (PX4_MAIN_AUTO, 6),
    "RTL": (PX4_MAIN_AUTO, 5),
    "POSCTL": (3, 0),
}

# ArduCopter's modes from pymavlink's generated dialect (COPTER_MODE, from ArduPilot's own
# XML), not a hand copy: the copy lacked TURTLE (28), which a real ArduCopter reports.
ARDUCOPTER: Mapping[int, str] = {
    number: entry.name.removeprefix("COPTER_MODE_")
    for number, entry in _ardupilotmega.enums["COPTER_MODE"].items()
    if entry.name != "COPTER_MODE_ENUM_END"
}
ARDUCOPTER_NUMBER: Mapping[str, int] = {v: k for k, v in ARDUCOPTER.items()}


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """HEARTBEAT.custom_mode for a PX4 main/sub mode (main in bits 16-23, sub in 24-31)."""
    return (main << 16) | (sub << 24)


def px4_mode_name(custom_mode: int) -> str:
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    if main == PX4_MAIN_AUTO:
        return PX4_AUTO_SUB.get(sub, f"AUTO_{sub}")
    return PX4_MAIN.get(main, f"MAIN_{main}")


def arducopter_mode_name(custom_mode: int) -> str:
    return ARDUCOPTER.get(custom_mode, f"MODE_{custom_mode}")
