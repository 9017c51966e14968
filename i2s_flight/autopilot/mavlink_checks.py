"""Plausibility checks on what the autopilot sends, before the pymavlink backend keeps it.

A MAVLink packet with a good CRC can still carry NaN, infinities or values outside the
message's definition (a quaternion of norm 0, a landed state of 200): a buggy or hostile
autopilot, or a corrupted link whose CRC happened to match. The backend's telemetry must
stay finite and valid, so such a message is refused whole and logged (rate-limited),
and the last good value is kept. Found by fuzzing the backend's receive path
(``fuzz/mavlink_app.py``).
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from collections.abc import Callable
from typing import Any

log = logging.getLogger(__name__)

MAX_POSITION_M = 1.0e7  # |x|, |y|, |z| of a local position; the codec's pose limit too
MAX_SPEED_M_S = 1.0e4
QUATERNION_NORM_TOL = 1.0e-2  # float32 on the wire: a unit quaternion is well within this
ANGLE_TOL_RAD = 1.0e-3
LANDED_STATES = range(0, 5)  # MAV_LANDED_STATE: UNDEFINED, ON_GROUND, IN_AIR, TAKEOFF, LANDING


def _finite_within(fields: dict[str, float], limit: float) -> str | None:
    for name, v in fields.items():
        if not (math.isfinite(v) and abs(v) <= limit):
            return f"{name}: expected a finite value within +-{limit:g}, got {v!r}"
    return None


def _local_position(m: Any) -> str | None:
    return _finite_within({"x": m.x, "y": m.y, "z": m.z}, MAX_POSITION_M) or _finite_within(
        {"vx": m.vx, "vy": m.vy, "vz": m.vz}, MAX_SPEED_M_S
    )


def _home_position(m: Any) -> str | None:
    return _finite_within({"x": m.x, "y": m.y, "z": m.z}, MAX_POSITION_M)


def _attitude_quaternion(m: Any) -> str | None:
    q = (m.q1, m.q2, m.q3, m.q4)
    if not all(math.isfinite(x) for x in q):
        return f"q: expected finite components, got {q}"
    norm = math.sqrt(sum(x * x for x in q))
    if abs(norm - 1.0) > QUATERNION_NORM_TOL:
        return f"q: expected a unit quaternion, got norm {norm:.4g} ({q})"
    return None


def _attitude(m: Any) -> str | None:
    for name, v, limit in (
        ("roll", m.roll, math.pi),
        ("pitch", m.pitch, math.pi / 2),
        ("yaw", m.yaw, math.pi),
    ):
        if not (math.isfinite(v) and abs(v) <= limit + ANGLE_TOL_RAD):
            return f"{name}: expected radians within +-{limit:.4f}, got {v!r}"
    return None


def _extended_sys_state(m: Any) -> str | None:
    if int(m.landed_state) not in LANDED_STATES:
        return f"landed_state: expected MAV_LANDED_STATE 0..4, got {m.landed_state}"
    return None


CHECKS: dict[str, Callable[[Any], str | None]] = {
    "LOCAL_POSITION_NED": _local_position,
    "HOME_POSITION": _home_position,
    "ATTITUDE_QUATERNION": _attitude_quaternion,
    "ATTITUDE": _attitude,
    "EXTENDED_SYS_STATE": _extended_sys_state,
}
"""Message type -> its check (None: fine, else what is wrong); unlisted types pass."""


class MessageGate:
    """Admit or refuse each received message; refusals are counted and logged (the first
    few of each type, then every 100th)."""

    def __init__(self) -> None:
        self.rejected: Counter[str] = Counter()

    def admit(self, msg: Any) -> bool:
        kind = msg.get_type()
        check = CHECKS.get(kind)
        problem = check(msg) if check is not None else None
        if problem is None:
            return True
        self.rejected[kind] += 1
        n = self.rejected[kind]
        if n <= 5 or n % 100 == 0:
            log.error("autopilot sent a bad %s (#%d, refused): %s", kind, n, problem)
        return False
