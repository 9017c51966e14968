"""The commander's motion primitives, pure and dialect-free: a straight :class:`Leg` of
the position setpoint (trapezoidal speed), the latest offboard setpoint, the RTL plan,
the mode-change record, the attitude P law, and the tuning constants they share.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from sitl.commander_profiles import NavMode
from sitl.vehicle import ControlTarget

LANDED_DEBOUNCE_S = 0.2  # on the ground this long (sim time) -> landed
BRAKE_ACC_M_S2 = 3.0  # vertical stopping-point model when entering HOLD
BRAKE_DONE_M_S = 0.2  # HOLD brakes horizontally (v = 0) until slower than this, then locks
LEG_ACCEL_M_S2 = 2.0  # acceleration of takeoff / RTL / reposition legs
ARMED_IDLE_THRUST_01 = 0.05  # armed on the ground: props turning, no lift
ATTITUDE_GAINS = (6.5, 6.5, 2.8)  # attitude setpoints -> body rates (MC_ROLL_P, _PITCH_P, _YAW_P)
FACE_VELOCITY_MIN_M_S = 0.5  # ArduPilot look-ahead yaw needs this much commanded speed
MAX_TAKEOFF_ALT_M = 1000.0  # above home; anything higher is a malformed command


@dataclass
class Leg:
    """A straight move of the position setpoint from ``start`` to ``goal``: trapezoidal speed
    profile (``speed_m_s`` cruise, ``accel_m_s2`` up and down), velocity feed-forward."""

    start: np.ndarray
    goal: np.ndarray
    speed_m_s: float
    t0_s: float
    tol_m: float = 0.25
    accel_m_s2: float = LEG_ACCEL_M_S2

    def setpoint(self, t_s: float) -> tuple[np.ndarray, np.ndarray, bool]:
        d = self.goal - self.start
        dist = float(np.linalg.norm(d))
        tau = t_s - self.t0_s
        if dist < 1e-9:
            return self.goal.copy(), np.zeros(3), True
        v, a = self.speed_m_s, self.accel_m_s2
        t_a = v / a
        if a * t_a * t_a > dist:  # never reaches cruise speed: triangle
            t_a = math.sqrt(dist / a)
            v = a * t_a
        t_c = (dist - a * t_a * t_a) / v
        t_end = 2.0 * t_a + t_c
        if tau >= t_end:
            return self.goal.copy(), np.zeros(3), True
        if tau <= 0.0:
            s, sv = 0.0, 0.0
        elif tau < t_a:
            s, sv = 0.5 * a * tau * tau, a * tau
        elif tau < t_a + t_c:
            s, sv = 0.5 * a * t_a * t_a + v * (tau - t_a), v
        else:
            r = t_end - tau
            s, sv = dist - 0.5 * a * r * r, a * r
        u = d / dist
        return self.start + u * s, u * sv, False

    def reached(self, t_s: float, p_ned_m: np.ndarray) -> bool:
        _, _, ramp_done = self.setpoint(t_s)
        return ramp_done and float(np.linalg.norm(p_ned_m - self.goal)) < self.tol_m


@dataclass
class Offboard:
    kind: Literal["setpoint", "rates", "attitude"]
    target: ControlTarget
    t_s: float
    q_ned_frd: np.ndarray | None = None


@dataclass
class ModeChange:
    t_s: float
    mode: NavMode
    reason: str


@dataclass
class Rtl:
    legs: list[Leg] = field(default_factory=list)
    landing: bool = False


def armed_idle() -> ControlTarget:
    return ControlTarget.rates(np.zeros(3), ARMED_IDLE_THRUST_01)


def expires(sp: Offboard) -> bool:
    """Velocity, acceleration, rate and attitude targets time out (GUID_TIMEOUT); positions do not."""
    return sp.kind != "setpoint" or bool(np.all(np.isnan(sp.target.p_ned_m)))


def attitude_rates(q_now: np.ndarray, q_sp: np.ndarray) -> np.ndarray:
    """Body rates that turn ``q_now`` toward ``q_sp`` (P on the error quaternion)."""
    w, x, y, z = q_now
    qi = np.array([w, -x, -y, -z])
    a, b = qi, q_sp
    e = np.array(
        [
            a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
            a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
            a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
            a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
        ]
    )
    sign = 1.0 if e[0] >= 0.0 else -1.0
    return 2.0 * sign * e[1:] * np.array(ATTITUDE_GAINS)
