"""The commander's per-mode control targets: what HOLD, TAKEOFF, LAND, RTL and OFFBOARD
[GUIDED] fly on each tick, and the speed limits and yaw policy on offboard setpoints.
A mixin of :class:`~sitl.commander.Commander` (its state is declared here for mypy and
set in ``Commander.reset``): the targets read and advance the same mode state that the
commands set, so one object keeps them exactly in step.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from sitl.commander_motion import (
    BRAKE_ACC_M_S2,
    BRAKE_DONE_M_S,
    FACE_VELOCITY_MIN_M_S,
    Leg,
    Offboard,
    Rtl,
    armed_idle,
    attitude_rates,
    expires,
)
from sitl.commander_profiles import FlightProfile, NavMode, Severity
from sitl.params import ParamStore
from sitl.vehicle import ControlTarget, VehicleState


class TargetsMixin:
    """Mode targets of :class:`~sitl.commander.Commander`."""

    params: ParamStore
    profile: FlightProfile
    home_p_ned_m: np.ndarray
    landed: bool
    _hold_p: np.ndarray | None
    _braking: bool
    _hold_yaw: float
    _takeoff_goal_z: float | None
    _leg: Leg | None
    _rtl: Rtl | None
    _land_xy: np.ndarray | None
    _sp: Offboard | None
    _mode_t_s: float
    _guided_expired: bool

    if TYPE_CHECKING:  # the commander's bookkeeping, which the targets also use

        def _enter(self, t_s: float, mode: NavMode, reason: str) -> None: ...

        def _say(self, severity: Severity, text: str) -> None: ...

    def _hold_target(self, t_s: float, st: VehicleState) -> ControlTarget:
        if self._leg is not None:
            p, v, _ = self._leg.setpoint(t_s)
            return ControlTarget(mode="setpoint", p_ned_m=p, v_ned_m_s=v, yaw_rad=self._hold_yaw)
        if self._hold_p is None:
            self._capture_hold(st)
        assert self._hold_p is not None
        if self._braking:
            if math.hypot(st.v_ned_m_s[0], st.v_ned_m_s[1]) > BRAKE_DONE_M_S:
                return ControlTarget(
                    mode="setpoint",
                    p_ned_m=np.array([math.nan, math.nan, self._hold_p[2]]),
                    v_ned_m_s=np.zeros(3),
                    yaw_rad=self._hold_yaw,
                )
            self._braking = False
            self._hold_p[:2] = st.p_ned_m[:2]
        return ControlTarget.hold_position(self._hold_p, self._hold_yaw)

    def _takeoff_target(self, t_s: float, st: VehicleState) -> ControlTarget:
        if self._takeoff_goal_z is None:
            self._takeoff_goal_z = float(self.home_p_ned_m[2]) - self.params.setting(
                "takeoff_alt_m"
            )
        if self._leg is None:  # the climb starts once armed
            start = st.p_ned_m.copy()
            goal = np.array([start[0], start[1], self._takeoff_goal_z])
            self._leg = Leg(start, goal, self.params.setting("takeoff_speed_m_s"), t_s, tol_m=0.1)
            self._hold_yaw = st.yaw_rad
        leg = self._leg
        if leg.reached(t_s, st.p_ned_m):
            goal = leg.goal.copy()
            self._enter(t_s, self.profile.mode_after_takeoff, "takeoff complete")
            self._hold_p = goal
            self._braking = False
            self._say(Severity.INFO, "Takeoff complete")
            return ControlTarget.hold_position(goal, self._hold_yaw)
        p, v, _ = leg.setpoint(t_s)
        return ControlTarget(mode="setpoint", p_ned_m=p, v_ned_m_s=v, yaw_rad=self._hold_yaw)

    def _land_target(self, t_s: float, st: VehicleState, xy: np.ndarray | None) -> ControlTarget:
        if self.landed:
            return armed_idle()
        if xy is None:
            xy = st.p_ned_m[:2].copy()
            self._land_xy = xy
        height_m = float(self.home_p_ned_m[2] - st.p_ned_m[2])
        slow = height_m <= self.params.setting("land_slow_alt_m")
        vz = self.params.setting("land_speed_m_s" if slow else "descend_speed_max_m_s")
        return ControlTarget(
            mode="setpoint",
            p_ned_m=np.array([xy[0], xy[1], math.nan]),
            v_ned_m_s=np.array([0.0, 0.0, vz]),
            yaw_rad=self._hold_yaw,
        )

    def _rtl_target(self, t_s: float, st: VehicleState) -> ControlTarget:
        if self._rtl is None:
            self._rtl = self._plan_rtl(t_s, st)
        rtl = self._rtl
        if rtl.legs and rtl.legs[0].reached(t_s, st.p_ned_m):
            rtl.legs.pop(0)
            if rtl.legs:  # the next leg starts from where the vehicle is now
                rtl.legs[0].t0_s = t_s
                rtl.legs[0].start = st.p_ned_m.copy()
            else:
                self._say(Severity.INFO, "RTL: landing at home")
        if not rtl.legs:
            rtl.landing = True
            return self._land_target(t_s, st, self.home_p_ned_m[:2])
        leg = rtl.legs[0]
        p, v, _ = leg.setpoint(t_s)
        return ControlTarget(mode="setpoint", p_ned_m=p, v_ned_m_s=v, yaw_rad=self._hold_yaw)

    def _plan_rtl(self, t_s: float, st: VehicleState) -> Rtl:
        if self.landed:
            return Rtl(legs=[])
        p = st.p_ned_m.copy()
        home = self.home_p_ned_m
        z_ret = min(float(p[2]), float(home[2]) - self.params.setting("rtl_alt_m"))
        climb = np.array([p[0], p[1], z_ret])
        over_home = np.array([home[0], home[1], z_ret])
        legs = [
            Leg(p, climb, self.params.setting("climb_speed_max_m_s"), t_s, tol_m=0.3),
            Leg(climb, over_home, self.params.setting("cruise_speed_m_s"), t_s, tol_m=0.5),
        ]
        self._say(Severity.INFO, f"RTL: return at {float(home[2]) - z_ret:.1f} m above home")
        return Rtl(legs=legs)

    def _offboard_target(self, t_s: float, st: VehicleState) -> ControlTarget:
        prof = self.profile
        sp = self._sp
        if sp is not None and prof.setpoints_only_in_offboard and sp.t_s < self._mode_t_s:
            sp = None  # a guided mode only flies targets sent since it was entered
        if (
            sp is not None
            and expires(sp)
            and t_s - sp.t_s > self.params.setting("guided_timeout_s")
        ):
            if not self._guided_expired:  # ArduPilot GUID_TIMEOUT: stop, then hold there
                self._guided_expired = True
                self._capture_hold(st)
            sp = None
        if self.landed and (sp is None or not prof.offboard_can_take_off):
            return armed_idle()
        if sp is None:
            return self._hold_target(t_s, st)
        if sp.kind == "attitude":
            assert sp.q_ned_frd is not None
            w = attitude_rates(st.q_ned_frd, sp.q_ned_frd) + sp.target.w_frd_rad_s
            return ControlTarget.rates(w, sp.target.thrust_01)
        if sp.kind == "rates":
            return sp.target
        return self._limited(sp.target)

    def _limited(self, t: ControlTarget) -> ControlTarget:
        """Clip velocities to the speed limits; fill axes nothing controls with v = 0; yaw policy."""
        v = t.v_ned_m_s.copy()
        free = np.isnan(t.p_ned_m) & np.isnan(v) & np.isnan(t.a_ned_m_s2)
        v[free] = 0.0
        vmax = self.params.setting("xy_speed_max_m_s")
        if np.isfinite(v[0]) and np.isfinite(v[1]):
            n = math.hypot(v[0], v[1])
            if n > vmax:
                v[:2] *= vmax / n
        if np.isfinite(v[2]):
            v[2] = min(
                max(v[2], -self.params.setting("climb_speed_max_m_s")),
                self.params.setting("descend_speed_max_m_s"),
            )
        yaw, yaw_rate = t.yaw_rad, t.yaw_rate_rad_s
        face = (
            self.profile.yaw_when_unset == "face_velocity"
            and math.isnan(yaw)
            and math.isnan(yaw_rate)
        )
        if face and np.all(np.isfinite(v[:2])) and math.hypot(v[0], v[1]) >= FACE_VELOCITY_MIN_M_S:
            yaw = math.atan2(v[1], v[0])
        return ControlTarget(
            mode="setpoint",
            p_ned_m=t.p_ned_m,
            v_ned_m_s=v,
            a_ned_m_s2=t.a_ned_m_s2,
            yaw_rad=yaw,
            yaw_rate_rad_s=yaw_rate,
        )

    def _capture_hold(self, st: VehicleState) -> None:
        """Hold here: brake horizontally first (PX4 Hold), altitude at the vertical stopping point."""
        v = st.v_ned_m_s
        p = st.p_ned_m.copy()
        p[2] += v[2] * abs(v[2]) / (2.0 * BRAKE_ACC_M_S2)
        self._hold_p = p
        self._hold_yaw = st.yaw_rad
        self._braking = math.hypot(v[0], v[1]) > BRAKE_DONE_M_S
