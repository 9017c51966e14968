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
  (setpoints younger than ``COM_OF_LOSS_T``); asked without one it answers ACCEPTED,
  stays in its mode and says "Switching to Offboard is currently not available" (the
  real v1.18, on the ground and in the air). When the stream is older than that it says
  "Failsafe activated" and applies ``COM_OBL_RC_ACT``: 0/1/2 (Position, Altitude,
  Stabilized) need RC, which the shim never has, so PX4's mode fallback ends in Return
  (``Failsafe::checkModeFallback``; the real one went to AUTO.RTL 1.04 s after the last
  setpoint); the failsafe mode sticks until a new mode command. [ArduPilot needs no
  stream; velocity, acceleration and rate targets older than ``GUID_TIMEOUT`` stop the
  vehicle, which then holds position.]
- Manual modes (POSCTL, ALTCTL, ...) need stick input, which the shim does not have:
  PX4 rejects them; ArduPilot accepts them on the ground only.
- Auto-disarm while landed: ``COM_DISARM_PRFLT`` after arming without a takeoff,
  ``COM_DISARM_LAND`` after a landing [``DISARM_DELAY``; LAND and RTL disarm at touchdown].
  PX4, once disarmed, goes back to the last mode the user chose that allows arming
  (PX4's ``UserModeIntention``: a mode command, Hold, a reposition or the Hold after a
  take-off; never LAND, RTL, TAKEOFF or a failsafe's mode), so after a LAND ordered from
  OFFBOARD it shows OFFBOARD again, disarmed.

All times are sim seconds.

The files: this one is the state machine (commands, the tick, landing detection,
auto-disarm, failsafes); ``commander_profiles.py`` the modes, enums and per-autopilot
profiles; ``commander_motion.py`` legs, setpoint records and the attitude law;
``commander_targets.py`` what each mode flies. Every name is still importable from here.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Literal

import numpy as np

from sitl.commander_failsafe import FailsafeMixin
from sitl.commander_motion import (
    ARMED_IDLE_THRUST_01,
    ATTITUDE_GAINS,
    BRAKE_ACC_M_S2,
    BRAKE_DONE_M_S,
    FACE_VELOCITY_MIN_M_S,
    LANDED_DEBOUNCE_S,
    LEG_ACCEL_M_S2,
    MAX_TAKEOFF_ALT_M,
    Leg,
    ModeChange,
    Offboard,
    Rtl,
    armed_idle,
)
from sitl.commander_profiles import (
    MANUAL_MODES,
    PROFILES,
    CommandResult,
    FlightProfile,
    LandedState,
    NavMode,
    Severity,
)
from sitl.commander_targets import TargetsMixin
from sitl.params import ParamStore
from sitl.realism import PREARM_TEXTS, Realism
from sitl.vehicle import ControlTarget, VehicleState

# Every name that lived here before the split into sitl/commander_*.py still imports from here.
__all__ = [
    "ARMED_IDLE_THRUST_01",
    "ATTITUDE_GAINS",
    "BRAKE_ACC_M_S2",
    "BRAKE_DONE_M_S",
    "FACE_VELOCITY_MIN_M_S",
    "LANDED_DEBOUNCE_S",
    "LEG_ACCEL_M_S2",
    "MANUAL_MODES",
    "MAX_TAKEOFF_ALT_M",
    "PROFILES",
    "CommandResult",
    "Commander",
    "FlightProfile",
    "LandedState",
    "ModeChange",
    "NavMode",
    "Severity",
]


class Commander(TargetsMixin, FailsafeMixin):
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
        self.user_mode = self.profile.boot_mode  # where PX4 returns when disarmed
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
        self._leg: Leg | None = None
        self._rtl: Rtl | None = None
        self._land_xy: np.ndarray | None = None
        self._sp: Offboard | None = None
        self.last_target = ControlTarget.idle()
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
        self._chose(NavMode.HOLD)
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
        self._leg = Leg(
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
            self._chose(mode)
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
                # The real PX4 acknowledges and stays where it is: only its HEARTBEAT
                # tells the client that nothing changed.
                self._say(Severity.CRITICAL, "Switching to Offboard is currently not available")
                return prof.offboard_unavailable
            self._enter(t_s, NavMode.OFFBOARD, "mode command")
            return CommandResult.ACCEPTED
        if mode is NavMode.TAKEOFF:
            return self.takeoff(t_s, st)
        if mode is NavMode.LAND:
            return self.land(t_s, st)
        if mode is NavMode.RTL:
            return self.rtl(t_s, st)
        if mode is NavMode.BRAKE:  # stops where it is and holds (flown as HOLD's brake)
            self._enter(t_s, NavMode.BRAKE, "mode command")
            return CommandResult.ACCEPTED
        return self.hold(t_s, st)

    def offboard_setpoint(self, t_s: float, target: ControlTarget) -> None:
        """Latest offboard/guided setpoint, already in NED (``mode`` "setpoint" or "rates")."""
        if self.profile.setpoints_only_in_offboard and self.mode is not NavMode.OFFBOARD:
            return
        kind: Literal["setpoint", "rates"] = "rates" if target.mode == "rates" else "setpoint"
        self._sp = Offboard(kind, target, t_s)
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
        self._sp = Offboard(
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
        # Kept for POSITION_TARGET_LOCAL_NED (what the position controller is asked for).
        idle = not self.armed or self.crashed
        self.last_target = ControlTarget.idle() if idle else self._target(t_s, state)
        return self.last_target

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
            return armed_idle()
        return self._hold_target(t_s, st)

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
            if reason != "disarmed":
                self._chose(mode)
        self.mode_log.append(ModeChange(t_s, mode, reason))

    def _chose(self, mode: NavMode) -> None:
        """A mode the user (or the take-off's end) chose: where PX4 returns once disarmed,
        unless arming is impossible there (LAND, RTL) or it is the take-off itself."""
        if mode not in self.profile.no_arm_modes and mode is not NavMode.TAKEOFF:
            self.user_mode = mode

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

    def _disarm(self, t_s: float, reason: str) -> None:
        self.armed = False
        self._leg = None
        self._say(Severity.INFO, reason)
        if self.profile.user_mode_after_disarm:
            if self.mode is not self.user_mode:
                self._enter(t_s, self.user_mode, "disarmed")
        elif self.mode in self.profile.hold_after_disarm_in:
            self._enter(t_s, NavMode.HOLD, "disarmed")
