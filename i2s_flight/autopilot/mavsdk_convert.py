"""Our types to MAVSDK's and back: pure conversions for the mavsdk backend."""

from __future__ import annotations

import math
from typing import Any

from mavsdk.asyncio.plugins.offboard import VelocityBodyYawspeed

from i2s_flight.types import BodyVelocityCommand

_MODE_NAMES = {"RETURN_TO_LAUNCH": "RTL"}  # otherwise MAVSDK's FlightMode names


def mode_name(flight_mode: Any) -> str:
    """MAVSDK's FlightMode as the app names modes (RTL, not RETURN_TO_LAUNCH)."""
    name = getattr(flight_mode, "name", str(flight_mode))
    return _MODE_NAMES.get(name, name)


def to_velocity_body_yawspeed(cmd: BodyVelocityCommand) -> VelocityBodyYawspeed:
    """Our rad/s yaw rate to MAVSDK's deg/s."""
    fwd, right, down = (float(v) for v in cmd.v_level_frd_m_s)
    return VelocityBodyYawspeed(fwd, right, down, math.degrees(cmd.yaw_rate_rad_s))
