"""The commander's PX4 failsafe and readiness: the offboard-loss action (COM_OBL_RC_ACT)
and what PX4 reports as ``pre_flight_checks_pass``. A mixin of
:class:`~sitl.commander.Commander` (its state is declared here for mypy and set in
``Commander.reset``).

PX4's semantics, from ``Failsafe::checkModeFallback`` and ``fromOffboardLossActParam``
(commander/failsafe/failsafe.cpp): 0 Position, 1 Altitude and 2 Stabilized are fallbacks
that need manual control; with no RC (the shim never has one) none can run and the
fallback ends in Return, which is what the real v1.18 did ("Failsafe activated", then
AUTO.RTL, 1.04 s after the setpoints stopped). 3 Return, 4 Land and 5 Hold are those
modes; 6 Terminate and 7 Disarm cut the motors.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from sitl.commander_motion import Offboard
from sitl.commander_profiles import FlightProfile, NavMode, Severity
from sitl.params import OBL_ACT_DISARM, OBL_ACT_HOLD, OBL_ACT_LAND, OBL_ACT_TERMINATE, ParamStore
from sitl.vehicle import VehicleState


class FailsafeMixin:
    """Offboard loss and readiness of :class:`~sitl.commander.Commander`."""

    params: ParamStore
    profile: FlightProfile
    mode: NavMode
    crashed: bool
    failsafe: str | None
    _sp: Offboard | None

    if TYPE_CHECKING:  # the commander's own, which the failsafe also uses

        def prearm_passed(self, t_s: float) -> bool: ...

        def offboard_stream_live(self, t_s: float) -> bool: ...

        def _enter(self, t_s: float, mode: NavMode, reason: str) -> None: ...

        def _say(self, severity: Severity, text: str) -> None: ...

        def _disarm(self, t_s: float, reason: str) -> None: ...

    def preflight_ok(self, t_s: float) -> bool:
        """PX4's ``pre_flight_checks_pass``: it could arm now, in this mode (its HEARTBEAT
        says MAV_STATE_UNINIT while not)."""
        if self.crashed or not self.prearm_passed(t_s) or self.mode in self.profile.no_arm_modes:
            return False
        return not (
            self.mode is NavMode.OFFBOARD
            and self.profile.offboard_needs_stream
            and not self.offboard_stream_live(t_s)
        )

    @property
    def offboard_kind(self) -> str | None:
        """What the latest offboard setpoint controls (setpoint, rates, attitude)."""
        return self._sp.kind if self._sp is not None else None

    def _offboard_loss(self, t_s: float, st: VehicleState) -> None:
        loss_s = self.params.setting("offboard_loss_s")
        if not self.profile.offboard_needs_stream or self.offboard_stream_live(t_s):
            return
        action = int(self.params.setting("offboard_loss_action"))
        self.failsafe = "offboard_loss"
        self._say(Severity.CRITICAL, "Failsafe activated")  # the real PX4's own words
        if action in (OBL_ACT_TERMINATE, OBL_ACT_DISARM):
            name = "Terminate" if action == OBL_ACT_TERMINATE else "Disarm"
            self._say(Severity.CRITICAL, f"Failsafe: no offboard signal for {loss_s:g} s - {name}")
            self._enter(t_s, NavMode.HOLD, "failsafe: offboard loss")
            self._disarm(t_s, f"Disarmed by failsafe ({name})")
            return
        # 0/1/2 (Position, Altitude, Stabilized) need RC; with none PX4 falls back to Return.
        mode = {OBL_ACT_LAND: NavMode.LAND, OBL_ACT_HOLD: NavMode.HOLD}.get(action, NavMode.RTL)
        self._say(Severity.CRITICAL, f"Failsafe: no offboard signal for {loss_s:g} s - {mode.name}")
        self._enter(t_s, mode, "failsafe: offboard loss")
