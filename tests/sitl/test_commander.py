"""Flight modes on sim time: the commander driving the real quadrotor model, no sockets."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import cast

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sitl.commander import Commander, CommandResult, LandedState, NavMode
from sitl.params import ParamStore
from sitl.vehicle import ControlTarget, QuadParams, Quadrotor, VehicleState


class Loop:
    """Commander + vehicle stepped as sitl/sim.py steps them, as fast as the CPU allows."""

    def __init__(self, autopilot: str = "px4", **params: float) -> None:
        self.params = ParamStore(autopilot, params)
        self.vehicle = Quadrotor(QuadParams(), VehicleState.at_rest(np.zeros(3), 0.0))
        self.cmd = Commander(self.params, np.zeros(3), 0.0, autopilot)
        self.t = 0.0
        self.max_climb_m_s = 0.0

    @property
    def st(self) -> VehicleState:
        return self.vehicle.state

    @property
    def alt(self) -> float:
        return -float(self.st.p_ned_m[2])

    def step(self) -> None:
        target = self.cmd.update(self.t, self.st)
        self.vehicle.step(target)
        self.t += self.vehicle.dt_s
        self.max_climb_m_s = max(self.max_climb_m_s, -float(self.st.v_ned_m_s[2]))

    def run(self, dt_s: float, each: Callable[[Loop], None] | None = None) -> None:
        end = self.t + dt_s
        while self.t < end:
            if each is not None:
                each(self)
            self.step()

    def until(
        self,
        cond: Callable[[Loop], bool],
        timeout_s: float,
        each: Callable[[Loop], None] | None = None,
    ) -> float:
        end = self.t + timeout_s
        while not cond(self):
            if self.t > end:
                raise AssertionError(
                    f"not reached within {timeout_s} s of sim time (mode {self.cmd.mode})"
                )
            if each is not None:
                each(self)
            self.step()
        return self.t

    def stream(self, target: ControlTarget) -> Callable[[Loop], None]:
        """An offboard stream at 20 Hz of sim time."""
        last = [-1.0]

        def each(loop: Loop) -> None:
            if loop.t - last[0] >= 0.05:
                last[0] = loop.t
                loop.cmd.offboard_setpoint(loop.t, target)

        return each

    def take_off(self) -> None:
        assert self.cmd.arm(self.t, self.st) == CommandResult.ACCEPTED
        assert self.cmd.takeoff(self.t, self.st) == CommandResult.ACCEPTED
        self.until(lambda lp: lp.cmd.mode is NavMode.HOLD, 10.0)
        self.run(1.0)

    def take_off_streaming(self) -> Callable[[Loop], None]:
        """Take off and stream zero-velocity setpoints for 0.2 s, ready to enter OFFBOARD;
        returns the stream to keep running."""
        self.take_off()
        each = self.stream(ControlTarget.velocity(np.zeros(3)))
        self.run(0.2, each)
        return each


def test_px4_takeoff_climbs_at_tko_speed_to_mis_takeoff_alt_then_holds() -> None:
    lp = Loop()
    assert lp.cmd.mode is NavMode.HOLD and lp.cmd.landed_state is LandedState.ON_GROUND
    assert lp.cmd.arm(lp.t, lp.st) == CommandResult.ACCEPTED
    lp.run(0.5)
    assert lp.cmd.landed and lp.alt == 0.0  # armed in Hold on the ground: idles
    assert lp.cmd.takeoff(lp.t, lp.st) == CommandResult.ACCEPTED
    lp.until(lambda lp: lp.cmd.landed_state is LandedState.TAKEOFF, 1.0)
    t_done = lp.until(lambda lp: lp.cmd.mode is NavMode.HOLD, 10.0)
    assert 1.4 < lp.max_climb_m_s < 1.8  # MPC_TKO_SPEED 1.5 (the lift-off lag is caught up)
    assert 2.5 / 1.5 < t_done - 0.5 < 4.5
    lp.run(3.0)
    assert lp.alt == pytest.approx(2.5, abs=0.1)
    assert np.linalg.norm(lp.st.p_ned_m[:2]) < 0.05
    assert lp.cmd.landed_state is LandedState.IN_AIR and lp.cmd.taken_off
    assert "Takeoff complete" in [t for _, t in lp.cmd.status_texts]


def test_px4_takeoff_before_arming_waits_and_lower_altitude_is_raised() -> None:
    lp = Loop(MIS_TAKEOFF_ALT=3.0)
    assert lp.cmd.takeoff(lp.t, lp.st, alt_m=1.0) == CommandResult.ACCEPTED  # raised to 3 m
    assert lp.cmd.mode is NavMode.TAKEOFF
    lp.run(2.0)
    assert lp.alt == 0.0 and not lp.cmd.armed
    assert lp.cmd.arm(lp.t, lp.st) == CommandResult.ACCEPTED
    lp.until(lambda lp: lp.cmd.mode is NavMode.HOLD, 10.0)
    lp.run(2.0)
    assert lp.alt == pytest.approx(3.0, abs=0.1)
    assert any("minimum takeoff altitude" in t for _, t in lp.cmd.status_texts)


def test_offboard_needs_a_live_stream_and_loss_triggers_rtl_in_time() -> None:
    lp = Loop(RTL_RETURN_ALT=5.0)
    lp.take_off()
    # The real PX4 v1.18: ACCEPTED, no mode change, and a text (issue 16).
    assert lp.cmd.set_mode(lp.t, NavMode.OFFBOARD, lp.st) == CommandResult.ACCEPTED
    assert lp.cmd.mode is NavMode.HOLD
    assert lp.cmd.status_texts[-1][1] == "Switching to Offboard is currently not available"
    fwd = ControlTarget.velocity(np.array([1.0, 0.0, 0.0]), yaw_rate_rad_s=0.0)
    each = lp.stream(fwd)
    lp.run(0.3, each)
    assert lp.cmd.set_mode(lp.t, NavMode.OFFBOARD, lp.st) == CommandResult.ACCEPTED
    lp.run(2.0, each)
    assert lp.st.v_ned_m_s[0] == pytest.approx(1.0, abs=0.15)
    # Stop streaming: the failsafe fires after COM_OF_LOSS_T (the real one: 1.04 s) and, with
    # COM_OBL_RC_ACT 0 (Position) and no RC, PX4's fallback ends in Return.
    t_last = lp.cmd._sp.t_s if lp.cmd._sp else math.nan
    t_fs = lp.until(lambda lp: lp.cmd.mode is not NavMode.OFFBOARD, 3.0)
    assert 1.0 <= t_fs - t_last <= 1.0 + 0.1
    assert lp.cmd.mode is NavMode.RTL and lp.cmd.failsafe == "offboard_loss"
    texts = [t for _, t in lp.cmd.status_texts]
    assert "Failsafe activated" in texts[-3:]
    # The failsafe sticks: a resumed stream does not take the vehicle back to OFFBOARD by itself.
    lp.run(1.0, each)
    assert lp.cmd.mode is NavMode.RTL


@pytest.mark.parametrize(
    ("action", "mode"),
    [(4, NavMode.LAND), (3, NavMode.RTL), (5, NavMode.HOLD), (1, NavMode.RTL), (2, NavMode.RTL)],
)
def test_offboard_loss_action_follows_com_obl_rc_act(action: int, mode: NavMode) -> None:
    lp = Loop(COM_OBL_RC_ACT=action, RTL_RETURN_ALT=5.0, COM_OF_LOSS_T=0.5)
    each = lp.take_off_streaming()
    assert lp.cmd.set_mode(lp.t, NavMode.OFFBOARD, lp.st) == CommandResult.ACCEPTED
    lp.run(1.0, each)
    t_last = lp.t
    t_fs = lp.until(lambda lp: lp.cmd.mode is not NavMode.OFFBOARD, 2.0)
    assert t_fs - t_last <= 0.5 + 0.1
    assert lp.cmd.mode is mode


def test_offboard_loss_disarm_action_cuts_the_motors() -> None:
    lp = Loop(COM_OBL_RC_ACT=7)
    each = lp.take_off_streaming()
    lp.cmd.set_mode(lp.t, NavMode.OFFBOARD, lp.st)
    lp.run(0.5, each)
    lp.until(lambda lp: not lp.cmd.armed, 2.0)
    assert lp.cmd.update(lp.t, lp.st).mode == "idle"


def test_land_then_auto_disarm_after_com_disarm_land_and_back_to_hold() -> None:
    lp = Loop()
    lp.take_off()
    assert lp.cmd.land(lp.t, lp.st) == CommandResult.ACCEPTED
    lp.until(lambda lp: lp.cmd.landed_state is LandedState.LANDING, 0.5)
    lp.run(1.0)
    assert -lp.st.v_ned_m_s[2] == pytest.approx(-0.7, abs=0.1)  # MPC_LAND_SPEED, down
    t_land = lp.until(lambda lp: lp.cmd.landed, 10.0)
    t_disarm = lp.until(lambda lp: not lp.cmd.armed, 5.0)
    assert t_disarm - t_land == pytest.approx(2.0, abs=0.05)
    assert lp.cmd.mode is NavMode.HOLD  # Land refuses arming, so PX4 returns to Hold
    assert lp.cmd.arm(lp.t, lp.st) == CommandResult.ACCEPTED


def test_preflight_auto_disarm_and_its_disable() -> None:
    lp = Loop(COM_DISARM_PRFLT=3.0)
    lp.cmd.arm(lp.t, lp.st)
    t = lp.until(lambda lp: not lp.cmd.armed, 5.0)
    assert t == pytest.approx(3.0, abs=0.05)
    lp = Loop(COM_DISARM_PRFLT=-1.0)
    lp.cmd.arm(lp.t, lp.st)
    lp.run(25.0)
    assert lp.cmd.armed


def test_rtl_climbs_returns_and_lands_at_home() -> None:
    lp = Loop(RTL_RETURN_ALT=5.0)
    lp.take_off()
    each = lp.stream(ControlTarget.hold_position(np.array([8.0, -4.0, -3.0]), yaw_rad=0.0))
    lp.run(0.2, each)
    lp.cmd.set_mode(lp.t, NavMode.OFFBOARD, lp.st)
    lp.until(lambda lp: bool(np.linalg.norm(lp.st.p_ned_m - [8.0, -4.0, -3.0]) < 0.2), 15.0, each)
    assert lp.cmd.rtl(lp.t, lp.st) == CommandResult.ACCEPTED
    peak = [0.0]

    def watch(loop: Loop) -> None:
        peak[0] = max(peak[0], loop.alt)

    lp.until(lambda lp: lp.cmd.landed, 30.0, watch)
    assert peak[0] == pytest.approx(5.0, abs=0.3)
    assert np.linalg.norm(lp.st.p_ned_m[:2]) < 0.3
    lp.until(lambda lp: not lp.cmd.armed, 3.0)


def test_crash_disarms_and_refuses_arming() -> None:
    lp = Loop()
    lp.take_off()
    lp.cmd.notify_crash(lp.t, "wall")
    assert not lp.cmd.armed and lp.cmd.crashed
    assert lp.cmd.status_texts[-2] == (0, "Crash: wall")
    assert lp.cmd.arm(lp.t, lp.st) == CommandResult.DENIED
    assert lp.cmd.takeoff(lp.t, lp.st) == CommandResult.DENIED


def test_px4_manual_modes_need_rc_and_disarm_in_air_needs_force() -> None:
    lp = Loop()
    assert lp.cmd.set_mode(lp.t, NavMode.POSCTL, lp.st) == CommandResult.TEMPORARILY_REJECTED
    lp.take_off()
    assert lp.cmd.disarm(lp.t, lp.st) == CommandResult.DENIED
    assert lp.cmd.disarm(lp.t, lp.st, force=True) == CommandResult.ACCEPTED
    assert lp.cmd.update(lp.t, lp.st).mode == "idle"


def test_attitude_and_rate_setpoints() -> None:
    lp = Loop()
    lp.take_off()
    hover = 1.0 / QuadParams().thrust_to_weight
    roll = math.radians(10.0)
    q = np.array([math.cos(roll / 2), math.sin(roll / 2), 0.0, 0.0])

    def att(loop: Loop) -> None:
        loop.cmd.offboard_attitude(loop.t, q, hover / math.cos(roll))

    lp.run(0.1, att)
    assert lp.cmd.set_mode(lp.t, NavMode.OFFBOARD, lp.st) == CommandResult.ACCEPTED
    lp.run(1.0, att)
    assert lp.st.euler_rad[0] == pytest.approx(roll, abs=math.radians(1.5))
    assert lp.st.v_ned_m_s[1] > 0.5  # rolled right: accelerating east

    def rates(loop: Loop) -> None:
        loop.cmd.offboard_setpoint(loop.t, ControlTarget.rates(np.array([0.0, 0.0, 0.5]), hover))

    lp.run(1.0, rates)
    assert lp.st.w_frd_rad_s[2] == pytest.approx(0.5, abs=0.1)


# --- ArduCopter profile ---------------------------------------------------------------------


def test_ardupilot_guided_takeoff_timeout_and_land_disarm() -> None:
    lp = Loop("ardupilot")
    c = lp.cmd
    assert c.mode is NavMode.STABILIZED
    assert c.takeoff(lp.t, lp.st, 3.0) == CommandResult.FAILED  # not GUIDED
    assert c.set_mode(lp.t, NavMode.GUIDED, lp.st) == CommandResult.ACCEPTED  # no stream needed
    assert c.takeoff(lp.t, lp.st, 3.0) == CommandResult.FAILED  # not armed
    assert c.arm(lp.t, lp.st) == CommandResult.ACCEPTED
    assert c.takeoff(lp.t, lp.st, None) == CommandResult.FAILED  # no altitude
    assert c.takeoff(lp.t, lp.st, 3.0) == CommandResult.ACCEPTED
    lp.until(lambda lp: lp.cmd.mode is NavMode.GUIDED, 10.0)
    assert 2.2 < lp.max_climb_m_s < 2.7  # WPNAV_SPEED_UP 250 cm/s
    lp.run(2.0)
    assert lp.alt == pytest.approx(3.0, abs=0.1)
    # A velocity target lasts GUID_TIMEOUT (3 s), then the vehicle stops and holds.
    c.offboard_setpoint(lp.t, ControlTarget.velocity(np.array([0.0, 1.0, 0.0]), yaw_rate_rad_s=0.0))
    y0, t0 = float(lp.st.p_ned_m[1]), lp.t
    lp.run(2.5)
    assert lp.st.v_ned_m_s[1] == pytest.approx(1.0, abs=0.15)
    lp.run(4.0)
    assert np.linalg.norm(lp.st.v_ned_m_s) < 0.1
    assert float(lp.st.p_ned_m[1]) - y0 == pytest.approx(3.0, abs=0.5)
    assert lp.t - t0 > 3.0 and c.mode is NavMode.GUIDED
    # With yaw and yaw rate both unset, ArduCopter turns toward the direction of travel.
    c.offboard_setpoint(lp.t, ControlTarget(mode="setpoint", v_ned_m_s=np.array([-1.0, 0.0, 0.0])))
    lp.run(2.0)
    assert abs(abs(lp.st.yaw_rad) - math.pi) < 0.2
    # LAND disarms at touchdown; LAND then refuses arming.
    assert c.set_mode(lp.t, NavMode.LAND, lp.st) == CommandResult.ACCEPTED
    lp.until(lambda lp: not lp.cmd.armed, 10.0)
    assert c.landed and c.mode is NavMode.LAND
    assert c.arm(lp.t, lp.st) == CommandResult.FAILED


def test_ardupilot_ignores_setpoints_outside_guided_and_manual_modes_in_air() -> None:
    lp = Loop("ardupilot")
    c = lp.cmd
    c.set_mode(lp.t, NavMode.GUIDED, lp.st)
    c.arm(lp.t, lp.st)
    c.takeoff(lp.t, lp.st, 2.0)
    lp.until(lambda lp: lp.cmd.mode is NavMode.GUIDED, 10.0)
    assert c.set_mode(lp.t, NavMode.STABILIZED, lp.st) == CommandResult.FAILED  # no RC in the air
    assert c.set_mode(lp.t, NavMode.LOITER, lp.st) == CommandResult.ACCEPTED
    p = lp.st.p_ned_m.copy()
    c.offboard_setpoint(lp.t, ControlTarget.velocity(np.array([2.0, 0.0, 0.0])))
    lp.run(2.0)
    assert np.linalg.norm(lp.st.p_ned_m - p) < 0.1


def test_unknown_autopilot_is_refused() -> None:
    with pytest.raises(ValueError, match="autopilot"):
        Commander(ParamStore(), np.zeros(3), 0.0, "inav")
    with pytest.raises(ValueError, match="autopilot"):
        ParamStore("inav")


# --- any command sequence: no exception, the vehicle state stays finite --------------------------

_finite = st.floats(-20.0, 20.0, allow_nan=False)
_ops = st.one_of(
    st.tuples(st.just("arm"), st.booleans()),
    st.tuples(st.just("disarm"), st.booleans()),
    st.tuples(
        st.just("takeoff"), st.one_of(st.none(), st.floats(allow_nan=True, allow_infinity=True))
    ),
    st.tuples(st.just("land"), st.none()),
    st.tuples(st.just("rtl"), st.none()),
    st.tuples(st.just("mode"), st.sampled_from(list(NavMode))),
    st.tuples(st.just("velocity"), st.tuples(_finite, _finite, st.floats(-3.0, 3.0))),
    st.tuples(st.just("position"), st.tuples(_finite, _finite, st.floats(-10.0, 0.0))),
    st.tuples(st.just("rates"), st.tuples(st.floats(-2.0, 2.0), st.floats(0.0, 1.0))),
    st.tuples(st.just("goto"), st.tuples(_finite, _finite, st.floats(-10.0, -1.0))),
    st.tuples(st.just("crash"), st.none()),
    st.tuples(st.just("run"), st.floats(0.0, 3.0)),
)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(autopilot=st.sampled_from(["px4", "ardupilot"]), ops=st.lists(_ops, max_size=12))
def test_any_command_sequence_keeps_the_loop_alive(
    autopilot: str, ops: list[tuple[str, object]]
) -> None:
    lp = Loop(autopilot, RTL_RETURN_ALT=3.0) if autopilot == "px4" else Loop(autopilot)
    c = lp.cmd
    for op, arg in ops:
        if op == "arm":
            c.arm(lp.t, lp.st, force=bool(arg))
        elif op == "disarm":
            c.disarm(lp.t, lp.st, force=bool(arg))
        elif op == "takeoff":
            c.takeoff(lp.t, lp.st, arg)  # type: ignore[arg-type]
        elif op == "land":
            c.land(lp.t, lp.st)
        elif op == "rtl":
            c.rtl(lp.t, lp.st)
        elif op == "mode":
            c.set_mode(lp.t, arg, lp.st)  # type: ignore[arg-type]
        elif op == "velocity":
            c.offboard_setpoint(lp.t, ControlTarget.velocity(np.array(arg), yaw_rate_rad_s=0.2))
        elif op == "position":
            c.offboard_setpoint(lp.t, ControlTarget.hold_position(np.array(arg)))
        elif op == "rates":
            yaw_rate, thrust = cast(tuple[float, float], arg)
            c.offboard_setpoint(lp.t, ControlTarget.rates(np.array([0.0, 0.0, yaw_rate]), thrust))
        elif op == "goto":
            c.goto(lp.t, np.array(arg))
        elif op == "crash":
            c.notify_crash(lp.t, "fuzz")
        else:
            lp.run(float(arg))  # type: ignore[arg-type]
        lp.run(0.1)
    assert np.all(np.isfinite(lp.st.p_ned_m)) and np.all(np.isfinite(lp.st.q_ned_frd))
    assert isinstance(c.landed_state, LandedState)
    if c.crashed:
        assert not c.armed


def test_px4_returns_to_the_users_last_armable_mode_once_disarmed() -> None:
    """PX4's UserModeIntention: disarming goes back to the last mode the user chose that
    allows arming; LAND, RTL, TAKEOFF and a failsafe's mode are never that mode."""
    lp = Loop()
    each = lp.take_off_streaming()  # TAKEOFF, then Hold (the take-off's end counts as chosen)
    assert lp.cmd.set_mode(lp.t, NavMode.OFFBOARD, lp.st) == CommandResult.ACCEPTED
    lp.run(0.5, each)
    assert lp.cmd.land(lp.t, lp.st) == CommandResult.ACCEPTED
    lp.until(lambda lp: not lp.cmd.armed, 20.0)
    assert lp.cmd.mode is NavMode.OFFBOARD and lp.cmd.user_mode is NavMode.OFFBOARD
    assert not lp.cmd.preflight_ok(lp.t)  # no stream: it cannot arm there
    assert lp.cmd.arm(lp.t, lp.st) == CommandResult.DENIED
    # A failsafe's mode is not the user's: after an offboard-loss landing, OFFBOARD again.
    lp = Loop(COM_OBL_RC_ACT=4)
    each = lp.take_off_streaming()
    lp.cmd.set_mode(lp.t, NavMode.OFFBOARD, lp.st)
    lp.run(0.5, each)
    lp.until(lambda lp: lp.cmd.mode is NavMode.LAND, 3.0)
    lp.until(lambda lp: not lp.cmd.armed, 20.0)
    assert lp.cmd.mode is NavMode.OFFBOARD
    assert lp.cmd.hold(lp.t, lp.st) == CommandResult.ACCEPTED and lp.cmd.preflight_ok(lp.t)
