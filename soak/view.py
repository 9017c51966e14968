"""The vehicle as the ground station sees it, rebuilt from ``gcs.jsonl`` records.

Pure: the live monitor (:mod:`soak.gcs`) and the invariant checker replay the same
records through :func:`apply_record`, so the runner's decisions and the report agree.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

MAV_STATE_CRITICAL = 5  # PX4 while a failsafe is active
MAV_STATE_EMERGENCY = 6  # the shim after a crash
LANDED_ON_GROUND = 1
HOLDING_SPEED_M_S = 0.3
SAFE_MODES = frozenset({"HOLD", "LAND"})
#: Wall seconds the vehicle may take, after a mission ends, to be landed or holding.
SETTLE_S = 10.0
#: ... or, once the autopilot has taken it into its Return failsafe (PX4's answer to an
#: offboard loss, as the real one did), to have flown home, landed and disarmed: a real
#: Return climbs, flies back, descends and waits COM_DISARM_LAND (the soak measured 10.4 s
#: from the app's link loss to the disarm).
RETURN_SETTLE_S = 40.0
RETURN_MODES = frozenset({"RTL"})


@dataclass
class VehicleView:
    """The newest of each field (``wall_s``: the last HEARTBEAT's arrival)."""

    wall_s: float = -math.inf
    sim_s: float = math.nan
    mode: str = "UNKNOWN"
    armed: bool = False
    system_status: int = 0
    landed_state: int = 0
    speed_m_s: float = math.nan
    p_ned_m: tuple[float, float, float] | None = None

    @property
    def crashed(self) -> bool:
        return self.system_status == MAV_STATE_EMERGENCY

    @property
    def on_ground_disarmed(self) -> bool:
        return not self.armed and self.landed_state == LANDED_ON_GROUND

    def text(self) -> str:
        return (
            f"mode {self.mode}, {'armed' if self.armed else 'disarmed'}, landed_state "
            f"{self.landed_state}, {self.speed_m_s:.2f} m/s"
        )


def apply_record(view: VehicleView, r: dict[str, Any]) -> None:
    """Update ``view`` from one ``gcs.jsonl`` record (other kinds are ignored)."""
    kind = r.get("kind")
    if kind == "heartbeat":
        view.wall_s = float(r["wall_s"])
        view.mode = str(r["mode"])
        view.armed = bool(r["armed"])
        view.system_status = int(r["system_status"])
    elif kind == "position":
        view.sim_s = float(r["sim_s"])
        p, v = r["p_ned_m"], r["v_ned_m_s"]
        view.p_ned_m = (float(p[0]), float(p[1]), float(p[2]))
        view.speed_m_s = math.hypot(float(v[0]), float(v[1]))
    elif kind == "landed":
        view.landed_state = int(r["landed_state"])
    elif kind == "sitl_start":  # a new simulator: forget the old vehicle
        fresh = VehicleView()
        for f in fields(VehicleView):
            setattr(view, f.name, getattr(fresh, f.name))


def returning(v: VehicleView) -> bool:
    """In the autopilot's Return, armed: safe if it ends landed and disarmed."""
    return v.armed and not v.crashed and v.mode in RETURN_MODES


def held_safely(v: VehicleView) -> bool:
    """Landed and disarmed, or hovering in a safe mode (HOLD, LAND) without drifting;
    never after a crash."""
    if v.crashed:
        return False
    if v.on_ground_disarmed:
        return True
    return v.armed and v.mode in SAFE_MODES and v.speed_m_s < HOLDING_SPEED_M_S
