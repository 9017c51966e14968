"""The shim's parameters: the part of PX4's (or ArduCopter's) set that the app and ground
stations (QGroundControl, MAVProxy) read for flight modes, failsafes, geofence and
offboard/guided behaviour.

Each parameter has a wire type, a default, an inclusive range and a unit; the tables are
packaged data files (``params_px4.csv``, ``params_ardupilot.csv``). Names, types and
defaults follow the upstream autopilot. The shim acts on some (the commander's roles below,
the geofence in :mod:`sitl.geofence`); the rest are served so that a ground station finds
them, and their doc string says "informational".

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

import csv
import io
import math
import struct
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from enum import IntEnum
from importlib import resources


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

# COM_OBL_RC_ACT values (PX4 "offboard loss failsafe mode"; sitl/commander_failsafe.py).
OBL_ACT_POSITION, OBL_ACT_ALTITUDE, OBL_ACT_MANUAL = 0, 1, 2
OBL_ACT_RETURN, OBL_ACT_LAND, OBL_ACT_HOLD, OBL_ACT_TERMINATE, OBL_ACT_DISARM = 3, 4, 5, 6, 7


def _load_table(filename: str) -> tuple[ParamSpec, ...]:
    """One autopilot's parameter table from its packaged CSV (name, type, default, min,
    max, unit, doc). A data file, not code: the table is long and only data."""
    text = resources.files("sitl").joinpath(filename).read_text(encoding="utf-8")
    types = {"F": F, "I8": I8, "I16": I16, "I32": I32}
    return tuple(
        ParamSpec(
            row["name"],
            types[row["type"]],
            float(row["default"]),
            float(row["min"]),
            float(row["max"]),
            row["unit"],
            row["doc"],
        )
        for row in csv.DictReader(io.StringIO(text))
    )


# Names, wire types and defaults are the upstream autopilot's (PX4's PARAM_DEFINE_* and
# module.yaml files; ArduCopter's Parameters.cpp/.h and the libraries' var_info tables).
# Ranges are the documented ones; the shim enforces them (the real autopilots leave that
# to the ground station), because a value outside them would break the simulation.
PX4_PARAMS: tuple[ParamSpec, ...] = _load_table("params_px4.csv")
ARDUPILOT_PARAMS: tuple[ParamSpec, ...] = _load_table("params_ardupilot.csv")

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

        PX4 (bytewise): an INT32 parameter's bits are in the float (the caller has already
        refused a ``param_type`` that is not the parameter's own, as PX4 does).
        ArduPilot (C cast) ignores ``param_type`` and casts the float to the parameter's
        type as ``AP_Param::set_float`` does: 0.01 added away from zero, truncated, clamped
        to the integer type's range.
        """
        spec = self.spec(name)
        if spec.type is ParamType.INT32 and bytewise:
            return float(decode_bytewise(wire))
        if spec.type.is_int and not bytewise and math.isfinite(wire):
            lo, hi = _INT_RANGES[spec.type]
            return float(max(lo, min(hi, math.trunc(wire + math.copysign(0.01, wire)))))
        return float(wire)

    @staticmethod
    def wire_type_matches(spec: ParamSpec, wire_type: int) -> bool:
        """PX4 writes a PARAM_SET only if its ``param_type`` is the parameter's: INT32 for
        an INT32 parameter, REAL32 for a float one ("param types mismatch" otherwise)."""
        return wire_type == int(spec.type)


_INT_RANGES: Mapping[ParamType, tuple[int, int]] = {
    ParamType.INT8: (-(2**7), 2**7 - 1),
    ParamType.INT16: (-(2**15), 2**15 - 1),
    ParamType.INT32: (-(2**31), 2**31 - 1),
}
