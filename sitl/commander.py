"""Flight modes on simulation time: arming, takeoff, hold, land, RTL, offboard, failsafes.

Dialect-free: the commander knows nothing of MAVLink. It takes commands (already
decoded into mode names, metres and NED), produces one :class:`ControlTarget` per
physics tick, and reports what a ground station must see (mode, armed, landed state,
status texts). Where PX4 and ArduCopter behave differently the difference is one
field of a :class:`FlightProfile`, and numbers come from the parameter store by role
(:meth:`ParamStore.setting`).

Behaviour (PX4 names; ArduPilot in brackets):
- Boot in HOLD [STABILIZE], disarmed, landed.
- ``takeoff``: PX4 switches to TAKEOFF from any mode (armed or not; the climb starts
  once armed), climbs to ``MIS_TAKEOFF_ALT`` above home at ``MPC_TKO_SPEED``, then HOLD
  at the takeoff point. [ArduPilot: only in GUIDED, armed and landed, to the commanded
  altitude at ``WPNAV_SPEED_UP``, then stays GUIDED holding that point.]
- HOLD brakes to a stopping point and holds it; landed, it idles.
- LAND descends at ``MPC_LAND_SPEED`` below ``MPC_LAND_ALT2`` (faster above), then idles;
  RTL climbs to ``RTL_RETURN_ALT`` (or keeps a higher altitude), flies home at
  ``MPC_XY_CRUISE`` and lands.
- OFFBOARD [GUIDED] tracks the latest setpoint. PX4 needs a live stream to enter
  (setpoints younger than ``COM_OF_LOSS_T``) and, when it is older than that, applies
  ``COM_OBL_RC_ACT`` (0/1/2 -> Hold: there is no RC; the failsafe mode sticks until a
  new mode command). [ArduPilot needs no stream; velocity, acceleration and rate
  targets older than ``GUID_TIMEOUT`` stop the vehicle, which then holds position.]
- Manual modes (POSCTL, ALTCTL, ...) need stick input, which the shim does not have:
  PX4 rejects them; ArduPilot accepts them on the ground only.
- Auto-disarm while landed: ``COM_DISARM_PRFLT`` after arming without a takeoff,
  ``COM_DISARM_LAND`` after a landing [``DISARM_DELAY``; LAND and RTL disarm at touchdown].
  PX4 goes back to HOLD when disarmed in LAND or RTL (those modes refuse arming).

All times are sim seconds.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum, IntEnum
from typing import Literal

import numpy as np

from sitl.params import (
    OBL_ACT_DISARM,
    OBL_ACT_LAND,
    OBL_ACT_RETURN,
    OBL_ACT_TERMINATE,
    ParamStore,
)
from sitl.realism import PREARM_TEXTS, Realism
from sitl.vehicle import ControlTarget, VehicleState


class NavMode(Enum):
    """Flight modes; each dialect maps them to its own custom-mode numbers."""

    MANUAL = "manual"
    STABILIZED = "stabilized"
    ALTCTL = "altctl"
    POSCTL = "posctl"
    ACRO = "acro"
    HOLD = "hold"
    TAKEOFF = "takeoff"
    LAND = "land"
    RTL = "rtl"
    OFFBOARD = "offboard"
    # Aliases: ArduPilot's names for the same behaviour.
    LOITER = "hold"
    GUIDED = "offboard"


MANUAL_MODES = frozenset(
    {NavMode.MANUAL, NavMode.STABILIZED, NavMode.ALTCTL, NavMode.POSCTL, NavMode.ACRO}
)


class LandedState(IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class CommandResult(IntEnum):
    """MAV_RESULT."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4
    IN_PROGRESS = 5


class Severity(IntEnum):
    """MAV_SEVERITY."""

    EMERGENCY = 0
    ALERT = 1
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6
    DEBUG = 7


@dataclass(frozen=True)
class FlightProfile:
    """How one autopilot family behaves where PX4 and ArduCopter differ."""

    name: str
    boot_mode: NavMode
    mode_after_takeoff: NavMode
    takeoff_modes: frozenset[NavMode] | None  # None: switch to TAKEOFF from any mode
    takeoff_needs_armed: bool
    takeoff_alt_is_minimum: bool  # PX4: a lower requested altitude is raised to MIS_TAKEOFF_ALT
    offboard_needs_stream: bool
    setpoints_only_in_offboard: bool
    offboard_can_take_off: bool
    yaw_when_unset: Literal["hold", "face_velocity"]
    manual_modes_on_ground: bool
    no_arm_modes: frozenset[NavMode]
    hold_after_disarm_in: frozenset[NavMode]
    disarm_at_touchdown_in: frozenset[NavMode]
    reject: CommandResult  # a refused mode change or takeoff
    deny: CommandResult  # a refused arm or disarm
    prearm_refusal: CommandResult  # ARM before the pre-arm checks pass (sitl/realism.py)
    no_arm_text: str  # the STATUSTEXT when arming in a mode that refuses it


PROFILES: Mapping[str, FlightProfile] = {
    "px4": FlightProfile(
        name="px4",
        boot_mode=NavMode.HOLD,
        mode_after_takeoff=NavMode.HOLD,
        takeoff_modes=None,
        takeoff_needs_armed=False,
        takeoff_alt_is_minimum=True,
        offboard_needs_stream=True,
        setpoints_only_in_offboard=False,
        offboard_can_take_off=True,
        yaw_when_unset="hold",
        manual_modes_on_ground=False,
        no_arm_modes=frozenset({NavMode.LAND, NavMode.RTL}),
        hold_after_disarm_in=frozenset({NavMode.LAND, NavMode.RTL}),
        disarm_at_touchdown_in=frozenset(),
        reject=CommandResult.TEMPORARILY_REJECTED,
        deny=CommandResult.DENIED,
        prearm_refusal=CommandResult.TEMPORARILY_REJECTED,
        no_arm_text="Arming denied: not possible in {mode}",
    ),
    "ardupilot": FlightProfile(
        name="ardupilot",
        boot_mode=NavMode.STABILIZED,
        mode_after_takeoff=NavMode.OFFBOARD,
        takeoff_modes=frozenset({NavMode.OFFBOARD}),
        takeoff_needs_armed=True,
        takeoff_alt_is_minimum=False,
        offboard_needs_stream=False,
        setpoints_only_in_offboard=True,
        offboard_can_take_off=False,
        yaw_when_unset="face_velocity",
        manual_modes_on_ground=True,
        no_arm_modes=frozenset({NavMode.LAND, NavMode.RTL}),
        hold_after_disarm_in=frozenset(),
        disarm_at_touchdown_in=frozenset({NavMode.LAND, NavMode.RTL}),
        reject=CommandResult.FAILED,
        deny=CommandResult.FAILED,
        prearm_refusal=CommandResult.FAILED,
        no_arm_text="Arm: {mode} mode not armable",
    ),
}

LANDED_DEBOUNCE_S = 0.2  # on the ground this long (sim time) -> landed
BRAKE_ACC_M_S2 = 3.0  # vertical stopping-point model when entering HOLD
BRAKE_DONE_M_S = 0.2  # HOLD brakes horizontally (v = 0) until slower than this, then locks
LEG_ACCEL_M_S2 = 2.0  # acceleration of takeoff / RTL / reposition legs
ARMED_IDLE_THRUST_01 = 0.05  # armed on the ground: props turning, no lift
ATTITUDE_GAINS = (6.5, 6.5, 2.8)  # attitude setpoints -> body rates (MC_ROLL_P, _PITCH_P, _YAW_P)
FACE_VELOCITY_MIN_M_S = 0.5  # ArduPilot look-ahead yaw needs this much commanded speed
MAX_TAKEOFF_ALT_M = 1000.0  # above home; anything higher is a malformed command


@dataclass
class _Leg:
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
class _Offboard:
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
class _Rtl:
    legs: list[_Leg] = field(default_factory=list)
    landing: bool = False


class Commander:
    """Flight-mode logic of one vehicle. Call :meth:`update` once per physics tick."""

    def __init__(
        self,
        params: ParamStore,
        home_p_ned_m: np.ndarray,
        home_yaw_rad: float,
        autopilot: str = "px4",
        realism: Realism | None = None,
    ) -> None:
        if autopilot not in PROFILES:
            raise ValueError(
                f"Commander: autopilot must be one of {sorted(PROFILES)}, got {autopilot!r}"
            )
        self.params = params
        self.profile = PROFILES[autopilot]
        self.autopilot = autopilot
        self.realism = realism or Realism()  # ideal unless the simulator says otherwise
        self.home_p_ned_m = np.asarray(home_p_ned_m, dtype=np.float64).reshape(3).copy()
        self.home_yaw_rad = float(home_yaw_rad)
        self.status_texts: deque[tuple[Severity, str]] = deque(maxlen=64)
        self.mode_log: list[ModeChange] = []
        self.reset(0.0)

    def reset(self, t_s: float) -> None:
        """Back to the boot state (after the simulation put the vehicle back home)."""
        self.armed = False
        self.crashed = False
        self.failsafe: str | None = None
        self.mode = self.profile.boot_mode
        self.landed = True
        self.taken_off = False
        self.t_armed_s = -math.inf
        self.t_landed_s = t_s
        self._ground_since_s: float | None = t_s
        self._state: VehicleState | None = None
        self._hold_p: np.ndarray | None = None
        self._braking = False
        self._hold_yaw = self.home_yaw_rad
        self._takeoff_goal_z: float | None = None
        self._leg: _Leg | None = None
        self._rtl: _Rtl | None = None
        self._land_xy: np.ndarray | None = None
        self._sp: _Offboard | None = None
        self._mode_t_s = t_s
        self._guided_expired = False
        self.mode_log.append(ModeChange(t_s, self.mode, "boot"))

    def prearm_passed(self, t_s: float) -> bool:
        """The estimator has aligned (sim time since boot, :mod:`sitl.realism`)."""
        return t_s >= self.realism.prearm_s

    # --- what a ground station sees -------------------------------------------------
    @property
    def landed_state(self) -> LandedState:
        if self.landed:
            return LandedState.ON_GROUND
        if self.mode is NavMode.TAKEOFF and self.armed:
            return LandedState.TAKEOFF
        if self.armed and (
            self.mode is NavMode.LAND or (self._rtl is not None and self._rtl.landing)
        ):
            return LandedState.LANDING
        return LandedState.IN_AIR

    @property
    def last_setpoint_t_s(self) -> float:
        """Sim time of the latest offboard setpoint (-inf: none yet)."""
        return self._sp.t_s if self._sp is not None else -math.inf

    def offboard_stream_live(self, t_s: float) -> bool:
        """PX4's proof of life: the last setpoint is younger than ``COM_OF_LOSS_T``."""
        return self._sp is not None and t_s - self._sp.t_s <= self.params.setting("offboard_loss_s")

    def _say(self, severity: Severity, text: str) -> None:
        self.status_texts.append((severity, text))

    # --- commands -------------------------------------------------------------------------
    def arm(
        self, t_s: float, state: VehicleState | None = None, force: bool = False
    ) -> CommandResult:
        self._observe(state)
        if self.armed:
            return CommandResult.ACCEPTED
        if self.crashed:
            self._say(Severity.CRITICAL, "Arming denied: vehicle crashed (reset the simulation)")
            return self.profile.deny
        if not force:
            if not self.prearm_passed(t_s):
                for text in PREARM_TEXTS[self.autopilot]:
                    self._say(Severity.CRITICAL, text)
                return self.profile.prearm_refusal
            if not self.landed:
                self._say(Severity.CRITICAL, "Arming denied: vehicle not landed")
                return self.profile.deny
            if self.mode in self.profile.no_arm_modes:
                self._say(Severity.CRITICAL, self.profile.no_arm_text.format(mode=self.mode.name))
                return self.profile.deny
            if (
                self.mode is NavMode.OFFBOARD
                and self.profile.offboard_needs_stream
                and not self.offboard_stream_live(t_s)
            ):
                self._say(Severity.CRITICAL, "Arming denied: no offboard signal")
                return self.profile.deny
        self.armed = True
        self.t_armed_s = t_s
        self.taken_off = False
        self._leg = None
        self._say(Severity.INFO, "Armed by external command" + (" (forced)" if force else ""))
        return CommandResult.ACCEPTED

    def disarm(
        self, t_s: float, state: VehicleState | None = None, force: bool = False
    ) -> CommandResult:
        self._observe(state)
        if not self.armed:
            return CommandResult.ACCEPTED
        if not self.landed and not force:
            self._say(Severity.CRITICAL, "Disarming denied: not landed")
            return self.profile.deny
        self._disarm(t_s, "Disarmed by external command" + (" (forced)" if force else ""))
        return CommandResult.ACCEPTED

    def takeoff(
        self, t_s: float, state: VehicleState | None = None, alt_m: float | None = None
    ) -> CommandResult:
        """Climb to ``alt_m`` above home (None: the dialect's default, PX4 ``MIS_TAKEOFF_ALT``)."""
        st = self._observe(state)
        prof = self.profile
        if self.crashed:
            self._say(Severity.CRITICAL, "Takeoff denied: vehicle crashed")
            return CommandResult.DENIED
        if prof.takeoff_modes is not None and self.mode not in prof.takeoff_modes:
            self._say(Severity.WARNING, f"Takeoff: not possible in {self.mode.name}")
            return prof.reject
        if prof.takeoff_needs_armed and not self.armed:
            self._say(Severity.WARNING, "Takeoff: motors not armed")
            return prof.reject
        if prof.takeoff_needs_armed and not self.landed:
            self._say(Severity.WARNING, "Takeoff: already flying")
            return prof.reject
        default_alt = self.params.setting("takeoff_alt_m")
        alt = default_alt if alt_m is None or not math.isfinite(alt_m) else float(alt_m)
        if prof.takeoff_alt_is_minimum and alt < default_alt:
            if alt < default_alt - 0.1:
                self._say(Severity.CRITICAL, f"Using minimum takeoff altitude: {default_alt:.2f} m")
            alt = default_alt
        if not 0.0 < alt <= MAX_TAKEOFF_ALT_M:
            self._say(
                Severity.WARNING, f"Takeoff: altitude {alt:g} m not in (0, {MAX_TAKEOFF_ALT_M:g}]"
            )
            return prof.reject
        goal_z = float(self.home_p_ned_m[2]) - alt
        if st is not None and not self.landed:
            goal_z = min(goal_z, float(st.p_ned_m[2]))  # already higher: keep the altitude
        self._enter(t_s, NavMode.TAKEOFF, f"takeoff to {alt:g} m")
        self._takeoff_goal_z = goal_z
        return CommandResult.ACCEPTED

    def land(self, t_s: float, state: VehicleState | None = None) -> CommandResult:
        self._observe(state)
        self._enter(t_s, NavMode.LAND, "land command")
        return CommandResult.ACCEPTED

    def rtl(self, t_s: float, state: VehicleState | None = None) -> CommandResult:
        self._observe(state)
        self._enter(t_s, NavMode.RTL, "return command")
        return CommandResult.ACCEPTED

    def hold(self, t_s: float, state: VehicleState | None = None) -> CommandResult:
        self._observe(state)
        if self.mode is not NavMode.HOLD:
            self._enter(t_s, NavMode.HOLD, "hold command")
        return CommandResult.ACCEPTED

    def goto(
        self,
        t_s: float,
        p_ned_m: np.ndarray,
        yaw_rad: float = math.nan,
        speed_m_s: float | None = None,
    ) -> CommandResult:
        """Reposition (PX4 DO_REPOSITION): HOLD at a new point, flown at ``speed_m_s`` (None: cruise)."""
        if self.crashed or not self.armed or self.landed:
            self._say(Severity.WARNING, "Reposition denied: not flying")
            return CommandResult.DENIED
        st = self._state
        self._enter(t_s, NavMode.HOLD, "reposition")
        start = st.p_ned_m.copy() if st is not None else np.asarray(p_ned_m, dtype=np.float64)
        self._leg = _Leg(
            start,
            np.asarray(p_ned_m, dtype=np.float64).copy(),
            speed_m_s if speed_m_s and speed_m_s > 0 else self.params.setting("cruise_speed_m_s"),
            t_s,
        )
        self._hold_p = self._leg.goal.copy()
        self._braking = False
        if math.isfinite(yaw_rad):
            self._hold_yaw = float(yaw_rad)
        return CommandResult.ACCEPTED

    def set_mode(
        self, t_s: float, mode: NavMode, state: VehicleState | None = None
    ) -> CommandResult:
        st = self._observe(state)
        prof = self.profile
        if mode is self.mode:
            return CommandResult.ACCEPTED
        if mode in MANUAL_MODES:
            if not (prof.manual_modes_on_ground and self.landed):
                self._say(
                    Severity.WARNING,
                    f"Switching to {mode.name} is currently not possible: no manual control input",
                )
                return prof.reject
            self._enter(t_s, mode, "mode command")
            return CommandResult.ACCEPTED
        if mode is NavMode.OFFBOARD:
            if prof.offboard_needs_stream and not self.offboard_stream_live(t_s):
                self._say(
                    Severity.WARNING,
                    "Switching to OFFBOARD is currently not possible: no offboard signal",
                )
                return prof.reject
            self._enter(t_s, NavMode.OFFBOARD, "mode command")
            return CommandResult.ACCEPTED
        if mode is NavMode.TAKEOFF:
            return self.takeoff(t_s, st)
        if mode is NavMode.LAND:
            return self.land(t_s, st)
        if mode is NavMode.RTL:
            return self.rtl(t_s, st)
        return self.hold(t_s, st)

    def offboard_setpoint(self, t_s: float, target: ControlTarget) -> None:
        """Latest offboard/guided setpoint, already in NED (``mode`` "setpoint" or "rates")."""
        if self.profile.setpoints_only_in_offboard and self.mode is not NavMode.OFFBOARD:
            return
        kind: Literal["setpoint", "rates"] = "rates" if target.mode == "rates" else "setpoint"
        self._sp = _Offboard(kind, target, t_s)
        self._guided_expired = False

    def offboard_attitude(
        self,
        t_s: float,
        q_ned_frd: np.ndarray,
        thrust_01: float,
        w_ff_frd_rad_s: np.ndarray | None = None,
    ) -> None:
        """An attitude setpoint (SET_ATTITUDE_TARGET with the attitude used), flown as body rates."""
        if self.profile.setpoints_only_in_offboard and self.mode is not NavMode.OFFBOARD:
            return
        w_ff = (
            np.zeros(3)
            if w_ff_frd_rad_s is None
            else np.nan_to_num(np.asarray(w_ff_frd_rad_s, dtype=np.float64))
        )
        q = np.asarray(q_ned_frd, dtype=np.float64).reshape(4)
        self._sp = _Offboard(
            "attitude", ControlTarget.rates(w_ff, thrust_01), t_s, q / np.linalg.norm(q)
        )
        self._guided_expired = False

    def notify_crash(self, t_s: float, what: str) -> None:
        if self.crashed:
            return
        self.crashed = True
        self._say(Severity.EMERGENCY, f"Crash: {what}")
        if self.armed:
            self._disarm(t_s, "Disarmed: crash")

    # --- the tick ----------------------------------------------------------------------------
    def update(self, t_s: float, state: VehicleState) -> ControlTarget:
        self._state = state
        if state.crashed and not self.crashed:
            self.notify_crash(t_s, "hard impact")
        self._update_landed(t_s, state)
        if self.armed:
            self._auto_disarm(t_s)
        if self.armed and self.mode is NavMode.OFFBOARD:
            self._offboard_loss(t_s, state)
        if not self.armed or self.crashed:
            return ControlTarget.idle()
        return self._target(t_s, state)

    def _target(self, t_s: float, st: VehicleState) -> ControlTarget:
        mode = self.mode
        if mode is NavMode.TAKEOFF:
            return self._takeoff_target(t_s, st)
        if mode is NavMode.LAND:
            return self._land_target(t_s, st, self._land_xy)
        if mode is NavMode.RTL:
            return self._rtl_target(t_s, st)
        if mode is NavMode.OFFBOARD:
            return self._offboard_target(t_s, st)
        # HOLD and (on the ground only) the manual modes.
        if self.landed and self._leg is None:
            return _armed_idle()
        return self._hold_target(t_s, st)

    # --- mode targets ------------------------------------------------------------------------------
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
            self._leg = _Leg(start, goal, self.params.setting("takeoff_speed_m_s"), t_s, tol_m=0.1)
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
            return _armed_idle()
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

    def _plan_rtl(self, t_s: float, st: VehicleState) -> _Rtl:
        if self.landed:
            return _Rtl(legs=[])
        p = st.p_ned_m.copy()
        home = self.home_p_ned_m
        z_ret = min(float(p[2]), float(home[2]) - self.params.setting("rtl_alt_m"))
        climb = np.array([p[0], p[1], z_ret])
        over_home = np.array([home[0], home[1], z_ret])
        legs = [
            _Leg(p, climb, self.params.setting("climb_speed_max_m_s"), t_s, tol_m=0.3),
            _Leg(climb, over_home, self.params.setting("cruise_speed_m_s"), t_s, tol_m=0.5),
        ]
        self._say(Severity.INFO, f"RTL: return at {float(home[2]) - z_ret:.1f} m above home")
        return _Rtl(legs=legs)

    def _offboard_target(self, t_s: float, st: VehicleState) -> ControlTarget:
        prof = self.profile
        sp = self._sp
        if sp is not None and prof.setpoints_only_in_offboard and sp.t_s < self._mode_t_s:
            sp = None  # a guided mode only flies targets sent since it was entered
        if (
            sp is not None
            and _expires(sp)
            and t_s - sp.t_s > self.params.setting("guided_timeout_s")
        ):
            if not self._guided_expired:  # ArduPilot GUID_TIMEOUT: stop, then hold there
                self._guided_expired = True
                self._capture_hold(st)
            sp = None
        if self.landed and (sp is None or not prof.offboard_can_take_off):
            return _armed_idle()
        if sp is None:
            return self._hold_target(t_s, st)
        if sp.kind == "attitude":
            assert sp.q_ned_frd is not None
            w = _attitude_rates(st.q_ned_frd, sp.q_ned_frd) + sp.target.w_frd_rad_s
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

    # --- bookkeeping --------------------------------------------------------------------------
    def _observe(self, state: VehicleState | None) -> VehicleState | None:
        if state is not None:
            self._state = state
        return self._state

    def _enter(self, t_s: float, mode: NavMode, reason: str) -> None:
        st = self._state
        self.mode = mode
        self._mode_t_s = t_s
        self._leg = None
        self._rtl = None
        self._land_xy = None
        self._takeoff_goal_z = None
        self._hold_p = None
        self._guided_expired = False
        if st is not None:
            self._hold_yaw = st.yaw_rad
            if not self.landed:
                self._capture_hold(st)
        if not reason.startswith("failsafe"):
            self.failsafe = None
        self.mode_log.append(ModeChange(t_s, mode, reason))

    def _capture_hold(self, st: VehicleState) -> None:
        """Hold here: brake horizontally first (PX4 Hold), altitude at the vertical stopping point."""
        v = st.v_ned_m_s
        p = st.p_ned_m.copy()
        p[2] += v[2] * abs(v[2]) / (2.0 * BRAKE_ACC_M_S2)
        self._hold_p = p
        self._hold_yaw = st.yaw_rad
        self._braking = math.hypot(v[0], v[1]) > BRAKE_DONE_M_S

    def _update_landed(self, t_s: float, st: VehicleState) -> None:
        if st.on_ground:
            if self._ground_since_s is None:
                self._ground_since_s = t_s
            debounced = t_s - self._ground_since_s >= LANDED_DEBOUNCE_S
            now_landed = self.landed or debounced or not self.armed
        else:
            self._ground_since_s = None
            now_landed = False
        if now_landed and not self.landed:
            self.t_landed_s = t_s
            if self.armed:
                self._say(Severity.INFO, "Landing detected")
        elif not now_landed and self.landed and self.armed:
            self.taken_off = True
        self.landed = now_landed

    def _auto_disarm(self, t_s: float) -> None:
        if not self.landed:
            return
        if self.taken_off and self.mode in self.profile.disarm_at_touchdown_in:
            self._disarm(t_s, "Disarmed by landing")
            return
        if self.mode is NavMode.TAKEOFF and not self.taken_off:
            return  # the climb is about to start
        timeout = self.params.setting("disarm_land_s" if self.taken_off else "disarm_preflight_s")
        since = max(self.t_armed_s, self.t_landed_s)
        if timeout > 0.0 and t_s - since > timeout:
            self._disarm(
                t_s,
                "Disarmed by auto disarm"
                + (" after landing" if self.taken_off else " (no takeoff)"),
            )

    def _offboard_loss(self, t_s: float, st: VehicleState) -> None:
        loss_s = self.params.setting("offboard_loss_s")
        if not self.profile.offboard_needs_stream or self.offboard_stream_live(t_s):
            return
        action = int(self.params.setting("offboard_loss_action"))
        self.failsafe = "offboard_loss"
        if action in (OBL_ACT_TERMINATE, OBL_ACT_DISARM):
            name = "Terminate" if action == OBL_ACT_TERMINATE else "Disarm"
            self._say(Severity.CRITICAL, f"Failsafe: no offboard signal for {loss_s:g} s - {name}")
            self._enter(t_s, NavMode.HOLD, "failsafe: offboard loss")
            self._disarm(t_s, f"Disarmed by failsafe ({name})")
            return
        mode = {OBL_ACT_RETURN: NavMode.RTL, OBL_ACT_LAND: NavMode.LAND}.get(action, NavMode.HOLD)
        self._say(Severity.CRITICAL, f"Failsafe: no offboard signal for {loss_s:g} s - {mode.name}")
        self._enter(t_s, mode, "failsafe: offboard loss")

    def _disarm(self, t_s: float, reason: str) -> None:
        self.armed = False
        self._leg = None
        self._say(Severity.INFO, reason)
        if self.mode in self.profile.hold_after_disarm_in:
            self._enter(t_s, NavMode.HOLD, "disarmed")


def _armed_idle() -> ControlTarget:
    return ControlTarget.rates(np.zeros(3), ARMED_IDLE_THRUST_01)


def _expires(sp: _Offboard) -> bool:
    """Velocity, acceleration, rate and attitude targets time out (GUID_TIMEOUT); positions do not."""
    return sp.kind != "setpoint" or bool(np.all(np.isnan(sp.target.p_ned_m)))


def _attitude_rates(q_now: np.ndarray, q_sp: np.ndarray) -> np.ndarray:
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
