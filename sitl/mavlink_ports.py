"""Where the simulated autopilot lives and what it streams: UDP ports, the geodetic
origin, default stream rates and ArduCopter's stream groups.

Plain data and pure geodesy, no sockets: :mod:`sitl.mavlink_px4` (the endpoint), the
soak rig and the tests all read these.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as _common

EARTH_RADIUS_M = 6371000.0  # PX4's map projection radius

# Default stream rates in Hz of sim time. API link ~ PX4 "onboard" mode, GCS ~ "normal".
API_RATES_HZ: Mapping[str, float] = {
    "SYS_STATUS": 5.0,
    "EXTENDED_SYS_STATE": 5.0,
    "ATTITUDE": 30.0,
    "ATTITUDE_QUATERNION": 30.0,
    "LOCAL_POSITION_NED": 30.0,
    "GLOBAL_POSITION_INT": 30.0,
    "GPS_RAW_INT": 5.0,
    "HOME_POSITION": 0.5,
    "BATTERY_STATUS": 1.0,
    "SYSTEM_TIME": 1.0,
    "VFR_HUD": 4.0,
}
GCS_RATES_HZ: Mapping[str, float] = {
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "ATTITUDE": 15.0,
    "ATTITUDE_QUATERNION": 10.0,
    "LOCAL_POSITION_NED": 5.0,
    "GLOBAL_POSITION_INT": 5.0,
    "GPS_RAW_INT": 1.0,
    "HOME_POSITION": 0.5,
    "BATTERY_STATUS": 0.5,
    "SYSTEM_TIME": 1.0,
    "VFR_HUD": 4.0,
}


# ArduCopter's REQUEST_DATA_STREAM groups, for the messages the shim has (MAV_DATA_STREAM).
_GROUPS: Mapping[int, tuple[str, ...]] = {
    _common.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "GPS_RAW_INT", "EXTENDED_SYS_STATE"),
    _common.MAV_DATA_STREAM_POSITION: ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"),
    _common.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    _common.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    _common.MAV_DATA_STREAM_EXTRA3: ("BATTERY_STATUS", "SYSTEM_TIME"),
}
DATA_STREAM_GROUPS: Mapping[int, tuple[str, ...]] = {
    _common.MAV_DATA_STREAM_ALL: tuple(name for names in _GROUPS.values() for name in names),
    **_GROUPS,
}


@dataclass(frozen=True)
class MavlinkPorts:
    """UDP ports of one simulated autopilot (PX4 SITL numbering)."""

    api_local: int = 14580
    api_remote: int = 14540
    gcs_local: int = 18570
    gcs_remote: int = 14550
    host: str = "127.0.0.1"

    @classmethod
    def for_instance(cls, n: int, host: str = "127.0.0.1") -> MavlinkPorts:
        """Instance ``n``: ``n`` added to every port (instance 1 -> 14581/14541/18571/14551)."""
        if not 0 <= n < 1000:
            raise ValueError(f"MavlinkPorts.for_instance: instance must be 0..999, got {n}")
        base = cls()
        return cls(
            base.api_local + n, base.api_remote + n, base.gcs_local + n, base.gcs_remote + n, host
        )

    @property
    def api_url(self) -> str:
        """What a client on this machine connects to for the API link (MAVSDK/pymavlink)."""
        return f"udpin://0.0.0.0:{self.api_remote}"


@dataclass(frozen=True)
class GeoRef:
    """Geodetic origin of the local NED frame (PX4 SITL's default home, Zurich)."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0

    def to_global(self, p_ned_m: np.ndarray) -> tuple[float, float, float]:
        n, e, d = (float(x) for x in p_ned_m)
        lat = self.lat_deg + math.degrees(n / EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(
            e / (EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg)))
        )
        return lat, lon, self.alt_m - d

    def to_local(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        n = math.radians(lat_deg - self.lat_deg) * EARTH_RADIUS_M
        e = (
            math.radians(lon_deg - self.lon_deg)
            * EARTH_RADIUS_M
            * math.cos(math.radians(self.lat_deg))
        )
        return np.array([n, e, self.alt_m - alt_m])
