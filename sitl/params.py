"""The shim's parameters: a small, documented subset of PX4's (or ArduCopter's) set.

Each parameter has a wire type, a default, an inclusive range and a unit. Only
parameters the shim actually uses are listed, plus a few that ground stations read
to recognise the vehicle. Names and defaults follow the upstream autopilot; where the
shim's meaning differs (there is no RC here) the doc string says so.

Wire encoding (PARAM_VALUE / PARAM_SET carry every value in a float field):
- PX4 packs INT32 values *bytewise* into that float (``MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE``):
  the int's four bytes are sent as if they were a float. See :func:`encode_bytewise`.
- ArduPilot casts (``PARAM_ENCODE_C_CAST``): the float simply holds the integer's value.

The flight logic never reads parameter names directly: it asks for a *setting* by a
dialect-free role (``takeoff_speed_m_s``), and each autopilot's table maps that role to
its own parameter and unit (:data:`ROLES`), e.g. PX4 ``MPC_TKO_SPEED`` in m/s and
ArduPilot ``WPNAV_SPEED_UP`` in cm/s.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from enum import IntEnum


class ParamType(IntEnum):
    """MAV_PARAM_TYPE values of the types the shim uses."""

    INT8 = 2
    INT16 = 4
    INT32 = 6
    REAL32 = 9

    @property
    def is_int(self) -> bool:
        return self is not ParamType.REAL32


@dataclass(frozen=True)
class ParamSpec:
    name: str
    type: ParamType
    default: float
    min: float
    max: float
    unit: str = ""
    doc: str = ""

    def __post_init__(self) -> None:
        if not 1 <= len(self.name) <= 16:
            raise ValueError(f"ParamSpec.name: 1..16 characters, got {self.name!r}")
        if not self.min <= self.default <= self.max:
            raise ValueError(
                f"ParamSpec {self.name}: default {self.default} outside [{self.min}, {self.max}]"
            )


I8, I16, I32, F = ParamType.INT8, ParamType.INT16, ParamType.INT32, ParamType.REAL32

# COM_OBL_RC_ACT values (PX4 "offboard loss failsafe mode").
OBL_ACT_POSITION, OBL_ACT_ALTITUDE, OBL_ACT_MANUAL = 0, 1, 2
OBL_ACT_RETURN, OBL_ACT_LAND, OBL_ACT_HOLD, OBL_ACT_TERMINATE, OBL_ACT_DISARM = 3, 4, 5, 6, 7

PX4_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec("MIS_TAKEOFF_ALT", F, 2.5, 0.0, 80.0, "m", "AUTO.TAKEOFF altitude above home."),
    ParamSpec("MPC_TKO_SPEED", F, 1.5, 1.0, 5.0, "m/s", "Climb rate during AUTO.TAKEOFF."),
    ParamSpec(
        "MPC_LAND_SPEED",
        F,
        0.7,
        0.2,
        3.0,
        "m/s",
        "Descent rate during the last metres of a landing.",
    ),
    ParamSpec(
        "MPC_LAND_ALT2",
        F,
        5.0,
        0.0,
        122.0,
        "m",
        "Below this height the landing descends at MPC_LAND_SPEED.",
    ),
    ParamSpec(
        "MPC_Z_VEL_MAX_UP", F, 3.0, 0.5, 8.0, "m/s", "Maximum climb rate (auto modes and offboard)."
    ),
    ParamSpec(
        "MPC_Z_VEL_MAX_DN",
        F,
        1.5,
        0.5,
        4.0,
        "m/s",
        "Maximum descent rate (auto modes and offboard).",
    ),
    ParamSpec(
        "MPC_XY_VEL_MAX",
        F,
        12.0,
        0.0,
        20.0,
        "m/s",
        "Maximum horizontal speed; offboard velocities are clipped to it.",
    ),
    ParamSpec(
        "MPC_XY_CRUISE", F, 5.0, 1.0, 20.0, "m/s", "Horizontal speed of RTL and reposition legs."
    ),
    ParamSpec(
        "RTL_RETURN_ALT",
        F,
        60.0,
        0.0,
        150.0,
        "m",
        "RTL climbs to this height above home (or keeps a higher one).",
    ),
    ParamSpec(
        "COM_OF_LOSS_T",
        F,
        1.0,
        0.0,
        60.0,
        "s",
        "Offboard setpoints older than this (sim time) are a loss.",
    ),
    ParamSpec(
        "COM_OBL_RC_ACT",
        I32,
        0,
        0,
        7,
        "",
        "Offboard loss action: 0 Position, 1 Altitude, 2 Manual, 3 Return, 4 Land, 5 Hold, "
        "6 Terminate, 7 Disarm. The shim has no RC, so 0, 1 and 2 fall back to Hold.",
    ),
    ParamSpec(
        "COM_DISARM_LAND",
        F,
        2.0,
        -1.0,
        20.0,
        "s",
        "Auto-disarm this long after landing (<= 0: never).",
    ),
    ParamSpec(
        "COM_DISARM_PRFLT",
        F,
        10.0,
        -1.0,
        20.0,
        "s",
        "Auto-disarm this long after arming without a takeoff (<= 0: never).",
    ),
    ParamSpec(
        "SYS_AUTOSTART",
        I32,
        4001,
        0,
        9999999,
        "",
        "Airframe id (4001 generic quadrotor x); informational.",
    ),
    ParamSpec("MAV_TYPE", I32, 2, 0, 100, "", "MAVLink vehicle type (2 quadrotor); informational."),
)

ARDUPILOT_PARAMS: tuple[ParamSpec, ...] = (
    ParamSpec(
        "GUID_TIMEOUT",
        F,
        3.0,
        0.1,
        5.0,
        "s",
        "GUIDED velocity/rate targets older than this: stop and hold.",
    ),
    ParamSpec("WPNAV_SPEED_UP", F, 250.0, 10.0, 1000.0, "cm/s", "Climb rate of a GUIDED takeoff."),
    ParamSpec("WPNAV_SPEED_DN", F, 150.0, 10.0, 500.0, "cm/s", "Descent rate above LAND_ALT_LOW."),
    ParamSpec("WPNAV_SPEED", F, 1000.0, 20.0, 2000.0, "cm/s", "Horizontal speed of the RTL leg."),
    ParamSpec(
        "LAND_SPEED", F, 50.0, 30.0, 200.0, "cm/s", "Descent rate of the final landing stage."
    ),
    ParamSpec(
        "LAND_ALT_LOW",
        I16,
        1000,
        100,
        10000,
        "cm",
        "Below this height LAND descends at LAND_SPEED.",
    ),
    ParamSpec(
        "RTL_ALT",
        I32,
        1500,
        30,
        300000,
        "cm",
        "RTL climbs to this height above home (or keeps a higher one).",
    ),
    ParamSpec("PILOT_SPEED_UP", I16, 250, 50, 500, "cm/s", "Maximum climb rate."),
    ParamSpec(
        "DISARM_DELAY",
        I8,
        10,
        0,
        127,
        "s",
        "Auto-disarm this long after landing / arming without takeoff (0: never).",
    ),
    ParamSpec("FRAME_CLASS", I8, 1, 0, 15, "", "Frame class (1 quad); informational."),
)

PARAM_TABLES: Mapping[str, tuple[ParamSpec, ...]] = {
    "px4": PX4_PARAMS,
    "ardupilot": ARDUPILOT_PARAMS,
}

# role -> (parameter, scale to SI) or a constant. Roles are what the commander reads.
Role = tuple[str, float] | float
ROLES: Mapping[str, Mapping[str, Role]] = {
    "px4": {
        "takeoff_alt_m": ("MIS_TAKEOFF_ALT", 1.0),
        "takeoff_speed_m_s": ("MPC_TKO_SPEED", 1.0),
        "land_speed_m_s": ("MPC_LAND_SPEED", 1.0),
        "land_slow_alt_m": ("MPC_LAND_ALT2", 1.0),
        "climb_speed_max_m_s": ("MPC_Z_VEL_MAX_UP", 1.0),
        "descend_speed_max_m_s": ("MPC_Z_VEL_MAX_DN", 1.0),
        "xy_speed_max_m_s": ("MPC_XY_VEL_MAX", 1.0),
        "cruise_speed_m_s": ("MPC_XY_CRUISE", 1.0),
        "rtl_alt_m": ("RTL_RETURN_ALT", 1.0),
        "offboard_loss_s": ("COM_OF_LOSS_T", 1.0),
        "offboard_loss_action": ("COM_OBL_RC_ACT", 1.0),
        "guided_timeout_s": math.inf,
        "disarm_land_s": ("COM_DISARM_LAND", 1.0),
        "disarm_preflight_s": ("COM_DISARM_PRFLT", 1.0),
    },
    "ardupilot": {
        "takeoff_alt_m": 0.0,  # ArduCopter takes the altitude from the command (param7)
        "takeoff_speed_m_s": ("WPNAV_SPEED_UP", 0.01),
        "land_speed_m_s": ("LAND_SPEED", 0.01),
        "land_slow_alt_m": ("LAND_ALT_LOW", 0.01),
        "climb_speed_max_m_s": ("PILOT_SPEED_UP", 0.01),
        "descend_speed_max_m_s": ("WPNAV_SPEED_DN", 0.01),
        "xy_speed_max_m_s": ("WPNAV_SPEED", 0.01),
        "cruise_speed_m_s": ("WPNAV_SPEED", 0.01),
        "rtl_alt_m": ("RTL_ALT", 0.01),
        "offboard_loss_s": math.inf,  # GUIDED needs no stream
        "offboard_loss_action": float(OBL_ACT_HOLD),
        "guided_timeout_s": ("GUID_TIMEOUT", 1.0),
        "disarm_land_s": ("DISARM_DELAY", 1.0),
        "disarm_preflight_s": ("DISARM_DELAY", 1.0),
    },
}


def encode_bytewise(value: int) -> float:
    """PX4: an INT32's four bytes reinterpreted as a float32 (what goes in ``param_value``)."""
    return float(struct.unpack("<f", struct.pack("<i", int(value)))[0])


def decode_bytewise(wire: float) -> int:
    """Inverse of :func:`encode_bytewise`."""
    return int(struct.unpack("<i", struct.pack("<f", wire))[0])


class ParamStore:
    """The live parameter values of one vehicle, in the upstream autopilot's order.

    ``get`` returns an ``int`` for integer types and a ``float`` for REAL32. ``set``
    validates type and range and raises ``ValueError`` naming the parameter, the value
    and the allowed range; an unknown name raises ``KeyError``.
    """

    def __init__(
        self, autopilot: str = "px4", overrides: Mapping[str, float] | None = None
    ) -> None:
        if autopilot not in PARAM_TABLES:
            raise ValueError(
                f"ParamStore: autopilot must be one of {sorted(PARAM_TABLES)}, got {autopilot!r}"
            )
        self.autopilot = autopilot
        self._specs: dict[str, ParamSpec] = {s.name: s for s in PARAM_TABLES[autopilot]}
        self._order: list[str] = [s.name for s in PARAM_TABLES[autopilot]]
        self._values: dict[str, int | float] = {
            s.name: self._coerce(s, s.default) for s in self._specs.values()
        }
        self._roles = ROLES[autopilot]
        for name, value in (overrides or {}).items():
            self.set(name, value)

    # --- lookup ----------------------------------------------------------------
    def __contains__(self, name: object) -> bool:
        return name in self._specs

    def __len__(self) -> int:
        return len(self._order)

    def spec(self, name: str) -> ParamSpec:
        try:
            return self._specs[name]
        except KeyError:
            raise KeyError(f"unknown parameter {name!r} for {self.autopilot}") from None

    def get(self, name: str) -> int | float:
        self.spec(name)
        return self._values[name]

    def index_of(self, name: str) -> int:
        self.spec(name)
        return self._order.index(name)

    def name_at(self, index: int) -> str:
        if not 0 <= index < len(self._order):
            raise IndexError(f"parameter index {index} outside 0..{len(self._order) - 1}")
        return self._order[index]

    def items(self) -> Iterator[tuple[str, int | float]]:
        for name in self._order:
            yield name, self._values[name]

    # --- update ------------------------------------------------------------------
    def set(self, name: str, value: float) -> int | float:
        """Validate and store; returns the stored value."""
        spec = self.spec(name)
        v = self._coerce(spec, value)
        self._values[name] = v
        return v

    @staticmethod
    def _coerce(spec: ParamSpec, value: float) -> int | float:
        try:
            f = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{spec.name}: {value!r} is not a number") from None
        if not math.isfinite(f):
            raise ValueError(f"{spec.name}: {value!r} is not finite")
        if spec.type.is_int and f != round(f):
            raise ValueError(f"{spec.name} ({spec.type.name}): {value!r} is not an integer")
        if not spec.min <= f <= spec.max:
            unit = f" {spec.unit}" if spec.unit else ""
            raise ValueError(f"{spec.name}: {f:g} outside [{spec.min:g}, {spec.max:g}]{unit}")
        if spec.type.is_int:
            return int(round(f))
        return float(struct.unpack("<f", struct.pack("<f", f))[0])  # what a float32 holds

    # --- roles (what the flight logic reads) -------------------------------------------
    def setting(self, role: str) -> float:
        """A dialect-free setting in SI units, from this autopilot's parameter for ``role``."""
        try:
            r = self._roles[role]
        except KeyError:
            raise KeyError(f"unknown setting {role!r}; known: {sorted(self._roles)}") from None
        if isinstance(r, tuple):
            name, scale = r
            return float(self._values[name]) * scale
        return float(r)

    # --- wire encoding --------------------------------------------------------------
    def wire_value(self, name: str, bytewise: bool) -> float:
        """The float that goes into PARAM_VALUE.param_value."""
        spec, v = self.spec(name), self._values[name]
        if spec.type is ParamType.INT32 and bytewise:
            return encode_bytewise(int(v))
        return float(v)

    def from_wire(self, name: str, wire: float, wire_type: int, bytewise: bool) -> float:
        """The value a PARAM_SET means, given the stored parameter's type.

        PX4 (bytewise): an INT32 parameter sent with an integer ``param_type`` has its bits
        in the float; sent as REAL32 its float value is taken (and must be integral).
        """
        spec = self.spec(name)
        if spec.type is ParamType.INT32 and bytewise and wire_type != ParamType.REAL32:
            return float(decode_bytewise(wire))
        return float(wire)
