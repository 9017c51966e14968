"""The vehicle's geofence as the autopilot reports it: configured or not, enabled or not,
breached or not, from the dialect's fence parameters and where the vehicle is relative to
home. Pure functions; SYS_STATUS reports the result (``MAV_SYS_STATUS_GEOFENCE``).

Ground stations read the SYS_STATUS bit: MAVProxy's fence module says "fence breach" the
moment ``onboard_control_sensors_health`` lacks it, and "fence present" / "fence enabled"
from the other two masks. So the health bit is set unless the vehicle really is outside an
active fence.

- ArduCopter (``AC_Fence``): *present* when ``FENCE_TYPE`` names a fence it can check (max
  altitude, circle, min altitude; a polygon only with points stored), *enabled* when present,
  ``FENCE_ENABLE`` is 1 and ``FENCE_ACTION`` is not 0 (report only), *breached* only while
  enabled: height >= ``FENCE_ALT_MAX``, distance from home >= ``FENCE_RADIUS``, height <=
  ``FENCE_ALT_MIN`` (type bit 3).
- PX4: a fence is *present* (and enabled unless ``GF_ACTION`` is 0) when
  ``GF_MAX_HOR_DIST`` or ``GF_MAX_VER_DIST`` is above 0 (PX4's own home-distance fence;
  no polygons are stored); *breached* beyond them. A real PX4 v1.14+ sends no geofence bits
  in SYS_STATUS at all (its health report has no geofence component), which MAVProxy reads
  as a breach; the shim sets the health bit instead (docs/sitl.md says so).

The shim reports a breach; it takes no fence action (``FENCE_ACTION`` / ``GF_ACTION``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from sitl.params import ParamStore

# Fence type bits (ArduPilot AC_FENCE_TYPE_*; PX4's home-distance fence uses the first two).
FENCE_ALT_MAX, FENCE_CIRCLE, FENCE_POLYGON, FENCE_ALT_MIN = 1, 2, 4, 8


@dataclass(frozen=True)
class FenceState:
    present: bool
    enabled: bool
    breached: int = 0  # bitmask of the fence types breached now (0: inside)

    @property
    def healthy(self) -> bool:
        return self.breached == 0


def fence_state(params: ParamStore, north_m: float, east_m: float, up_m: float) -> FenceState:
    """The fence of ``params``'s autopilot for a vehicle ``north_m``/``east_m`` from home and
    ``up_m`` above it."""
    if params.autopilot == "ardupilot":
        return _ardupilot(params, north_m, east_m, up_m)
    return _px4(params, north_m, east_m, up_m)


def _ardupilot(params: ParamStore, north_m: float, east_m: float, up_m: float) -> FenceState:
    types = int(params.get("FENCE_TYPE"))
    checkable = types & (FENCE_ALT_MAX | FENCE_CIRCLE | FENCE_ALT_MIN)
    if types & FENCE_POLYGON and int(params.get("FENCE_TOTAL")) > 0:
        checkable |= FENCE_POLYGON
    present = checkable != 0
    on = present and int(params.get("FENCE_ENABLE")) == 1
    enabled = on and int(params.get("FENCE_ACTION")) != 0
    breached = 0
    if on:
        if types & FENCE_ALT_MAX and up_m >= float(params.get("FENCE_ALT_MAX")):
            breached |= FENCE_ALT_MAX
        if types & FENCE_CIRCLE and math.hypot(north_m, east_m) >= float(
            params.get("FENCE_RADIUS")
        ):
            breached |= FENCE_CIRCLE
        if types & FENCE_ALT_MIN and up_m <= float(params.get("FENCE_ALT_MIN")):
            breached |= FENCE_ALT_MIN
    return FenceState(present, enabled, breached)


def _px4(params: ParamStore, north_m: float, east_m: float, up_m: float) -> FenceState:
    hor_m = float(params.get("GF_MAX_HOR_DIST"))
    ver_m = float(params.get("GF_MAX_VER_DIST"))
    present = hor_m > 0 or ver_m > 0
    enabled = present and int(params.get("GF_ACTION")) != 0
    breached = 0
    if hor_m > 0 and math.hypot(north_m, east_m) > hor_m:
        breached |= FENCE_CIRCLE
    if ver_m > 0 and up_m > ver_m:
        breached |= FENCE_ALT_MAX
    return FenceState(present, enabled, breached)
