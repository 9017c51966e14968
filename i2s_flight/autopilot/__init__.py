"""Autopilot backends behind one protocol, chosen by name.

``open_autopilot("mavlink", "udpin://0.0.0.0:14540")`` (pymavlink; PX4 or ArduPilot,
detected from the HEARTBEAT or forced with ``dialect="px4"|"ardupilot"``) or
``open_autopilot("mavsdk", ...)`` (MAVSDK 4.x; PX4 or ArduPilot, from the HEARTBEAT). A backend's module (and its
pymavlink or MAVSDK import) loads only when one is built.
"""

from __future__ import annotations

from typing import Any

from i2s_flight.autopilot.base import (
    AUTOPILOTS,
    Autopilot,
    AutopilotError,
    CommandDenied,
    CommandTimeout,
    ConnectionLost,
    ConnectionTimeout,
    NotConnected,
    NotReady,
    StateTimeout,
    Telemetry,
    VehicleStateError,
)
from i2s_flight.autopilot.url import ConnectionUrl, ConnectionUrlError, parse_url


@AUTOPILOTS.register("mavlink")
def _mavlink(**kwargs: Any) -> Autopilot:
    from i2s_flight.autopilot.mavlink import MavlinkAutopilot

    return MavlinkAutopilot(**kwargs)


@AUTOPILOTS.register("mavsdk")
def _mavsdk(**kwargs: Any) -> Autopilot:
    from i2s_flight.autopilot.mavsdk import MavsdkAutopilot

    return MavsdkAutopilot(**kwargs)


def open_autopilot(name: str, url: str, **kwargs: Any) -> Autopilot:
    """Build (not connect) a registered backend; the URL is validated here, before any I/O.

    >>> ap = open_autopilot("mavlink", "udpin://0.0.0.0:14540", dialect="px4")
    """
    return AUTOPILOTS.create(name, url=parse_url(url), **kwargs)


__all__ = [
    "AUTOPILOTS",
    "Autopilot",
    "AutopilotError",
    "CommandDenied",
    "CommandTimeout",
    "ConnectionLost",
    "ConnectionTimeout",
    "ConnectionUrl",
    "ConnectionUrlError",
    "NotConnected",
    "NotReady",
    "StateTimeout",
    "Telemetry",
    "VehicleStateError",
    "open_autopilot",
    "parse_url",
]
