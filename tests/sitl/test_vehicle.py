"""The quadrotor model and its PX4-like cascade: hover, velocity, yaw, ground, crash, determinism."""

from __future__ import annotations

import copy
import math
import sys
import threading
import time

import numpy as np
import pytest

from i2s_flight.frames import euler_to_matrix, matrix_to_quat
from sitl.vehicle import ControlTarget, QuadParams, Quadrotor, VehicleState

HOVER_P_NED_M = np.array([0.0, 0.0, -2.5])


def run(q: Quadrotor, target: ControlTarget, seconds: float) -> list[VehicleState]:
    states = []
    for _ in range(round(seconds / q.dt_s)):
        q.step(target)
        states.append(q.state)
    return states


def climb_to_hover(yaw_rad: float = 0.0) -> Quadrotor:
    """From the ground at home, climb to 2.5 m with a position target and let it settle."""
    q = Quadrotor(QuadParams(), VehicleState.at_rest(np.zeros(3), yaw_rad))
    run(q, ControlTarget.hold_position(HOVER_P_NED_M, yaw_rad), 10.0)
    return q


@pytest.fixture(scope="module")
def hovering() -> Quadrotor:
    return climb_to_hover()


@pytest.fixture
def hover(hovering: Quadrotor) -> Quadrotor:
    return copy.deepcopy(hovering)


def test_climb_then_hover_holds_position(hovering: Quadrotor) -> None:
    assert not hovering.state.on_ground
    q = copy.deepcopy(hovering)
    p0 = q.state.p_ned_m.copy()
    assert np.linalg.norm(p0 - HOVER_P_NED_M) < 0.02
    states = run(q, ControlTarget.hold_position(HOVER_P_NED_M, 0.0), 10.0)
    drift_m = max(float(np.linalg.norm(s.p_ned_m - p0)) for s in states)
    print(f"hover drift over 10 s: {drift_m * 1000:.2f} mm")
    assert drift_m < 0.02
    # At hover the motors carry the weight: collective = 1 / thrust_to_weight.
    assert np.allclose(q.motors_01, q.params.hover_thrust_01, atol=0.005)


def test_climb_reaches_altitude_without_touching_limits() -> None:
    q = Quadrotor()
    states = run(q, ControlTarget.hold_position(HOVER_P_NED_M, 0.0), 4.0)
    z = np.array([s.p_ned_m[2] for s in states])
    vz = np.array([s.v_ned_m_s[2] for s in states])
    liftoff_s = next(s.t_s for s in states if not s.on_ground)
    assert liftoff_s < 0.1  # the motors spin up (20 ms lag) and it leaves the ground
    assert -vz.min() <= q.params.max_vel_up_m_s + 0.05
    assert -z.max() < 2.5 + 0.1  # little overshoot
    assert abs(z[-1] + 2.5) < 0.05


def test_velocity_north_travels_three_metres(hover: Quadrotor) -> None:
    p0 = hover.state.p_ned_m.copy()
    states = run(hover, ControlTarget.velocity(np.array([1.0, 0.0, 0.0])), 3.0)
    assert abs(states[-1].v_ned_m_s[0] - 1.0) < 0.1
    run(hover, ControlTarget.velocity(np.zeros(3)), 4.0)
    d = hover.state.p_ned_m - p0
    print(f"1 m/s north for 3 s, then stop: travelled {d[0]:.3f} m north, {d[1]:.4f} m east")
    assert abs(d[0] - 3.0) < 0.2
    assert abs(d[1]) < 0.02
    assert np.linalg.norm(hover.state.v_ned_m_s) < 0.05


def test_body_forward_at_yaw_90_goes_east() -> None:
    q = climb_to_hover(yaw_rad=math.pi / 2)
    p0 = q.state.p_ned_m.copy()
    for _ in range(round(3.0 / q.dt_s)):
        q.step(ControlTarget.velocity_body(np.array([1.0, 0.0, 0.0]), q.state.yaw_rad))
    run(q, ControlTarget.velocity(np.zeros(3)), 4.0)
    d = q.state.p_ned_m - p0
    assert abs(d[1] - 3.0) < 0.2
    assert abs(d[0]) < 0.02
    assert abs(q.state.yaw_rad - math.pi / 2) < 0.01


def test_yaw_rate_turns_heading(hover: Quadrotor) -> None:
    yaw0 = hover.state.yaw_rad
    run(hover, ControlTarget.velocity(np.zeros(3), yaw_rate_rad_s=0.5), 2.0)
    turned_2s = hover.state.yaw_rad - yaw0
    run(hover, ControlTarget.velocity(np.zeros(3), yaw_rate_rad_s=0.0), 2.0)
    turned = hover.state.yaw_rad - yaw0
    print(f"0.5 rad/s for 2 s: heading +{turned_2s:.3f} rad at 2 s, +{turned:.3f} rad settled")
    assert abs(turned_2s - 1.0) < 0.1
    assert abs(turned - 1.0) < 0.1
    assert abs(hover.state.w_frd_rad_s[2]) < 0.02  # heading held after the rate goes to 0


def test_yaw_target_is_reached(hover: Quadrotor) -> None:
    states = run(hover, ControlTarget.hold_position(HOVER_P_NED_M, math.radians(90.0)), 4.0)
    yaw = np.array([s.yaw_rad for s in states])
    assert abs(math.degrees(yaw[-1]) - 90.0) < 1.0
    assert math.degrees(yaw.max()) < 105.0


def test_forward_acceleration_pitches_nose_down(hover: Quadrotor) -> None:
    states = run(hover, ControlTarget.velocity(np.array([1.0, 0.0, 0.0])), 1.0)
    pitch_deg = np.degrees([s.euler_rad[1] for s in states])
    roll_deg = np.degrees([s.euler_rad[0] for s in states])
    print(f"pitch in the first second of a forward start: min {pitch_deg.min():.2f} deg")
    assert pitch_deg.min() < -3.0
    assert pitch_deg.max() < 0.5  # never nose up while speeding up
    assert np.abs(roll_deg).max() < 0.1
    # The thrust tilts forward: the body z axis (down) leans back, its north part < 0.
    assert states[125].R_ned_frd[0, 2] < 0.0


@pytest.mark.parametrize("v_north_m_s", [0.0, 2.0])
def test_altitude_holds_in_velocity_mode(hover: Quadrotor, v_north_m_s: float) -> None:
    z0 = hover.state.p_ned_m[2]
    states = run(hover, ControlTarget.velocity(np.array([v_north_m_s, 0.0, 0.0])), 5.0)
    dz_m = max(abs(s.p_ned_m[2] - z0) for s in states)
    print(f"altitude drift with vz = 0 at {v_north_m_s} m/s north over 5 s: {dz_m * 1000:.1f} mm")
    assert dz_m < 0.05


def test_idle_on_ground_stays_put() -> None:
    start = VehicleState.at_rest(np.array([1.0, -2.0, 0.0]), 0.3)
    q = Quadrotor(state=start)
    states = run(q, ControlTarget.idle(), 4.0)
    for s in (states[0], states[-1]):
        assert s.on_ground and not s.crashed
        assert np.array_equal(s.p_ned_m, start.p_ned_m)
        assert np.array_equal(s.v_ned_m_s, np.zeros(3))
    assert abs(q.state.yaw_rad - 0.3) < 1e-12
    assert q.state.t_s == pytest.approx(4.0, abs=1e-9)


def test_sitting_on_ground_with_a_target_winds_up_nothing() -> None:
    """Ten seconds on the ground pushing down and sideways, then the same takeoff as fresh."""
    push = ControlTarget.hold_position(np.array([3.0, 0.0, 0.3]), 0.0)
    takeoff = ControlTarget.hold_position(np.array([0.0, 0.0, -2.5]), 0.0)
    sat = Quadrotor()
    run(sat, push, 10.0)
    assert sat.state.on_ground and np.array_equal(sat.state.p_ned_m, np.zeros(3))
    fresh = Quadrotor()
    a = run(sat, takeoff, 5.0)
    b = run(fresh, takeoff, 5.0)
    pa = np.array([s.p_ned_m for s in a])
    pb = np.array([s.p_ned_m for s in b])
    assert np.abs(pa - pb).max() < 0.05
    assert np.linalg.norm(pa[-1] - takeoff.p_ned_m) < 0.05


def test_fall_from_10_m_with_idle_crashes() -> None:
    q = Quadrotor(state=VehicleState.at_rest(np.array([0.0, 0.0, -10.0]), 0.0))
    assert not q.state.on_ground
    states = run(q, ControlTarget.idle(), 3.0)
    assert states[0].v_ned_m_s[2] > 0.0  # motors off: it falls
    assert q.state.crashed and q.state.on_ground
    assert q.state.p_ned_m[2] == 0.0
    # A crashed vehicle ignores its setpoints.
    run(q, ControlTarget.hold_position(HOVER_P_NED_M), 2.0)
    assert q.state.crashed and q.state.on_ground and q.state.p_ned_m[2] == 0.0


def test_landing_slowly_does_not_crash(hover: Quadrotor) -> None:
    states = run(hover, ControlTarget.hold_position(np.array([0.0, 0.0, 0.5]), 0.0), 6.0)
    vz_max = max(s.v_ned_m_s[2] for s in states)
    assert vz_max <= hover.params.max_vel_down_m_s + 0.1
    assert hover.state.on_ground and not hover.state.crashed
    r, p, _ = hover.state.euler_rad
    assert r == 0.0 and p == 0.0


def test_crash_in_air_cuts_motors_and_stays_crashed(hover: Quadrotor) -> None:
    hover.crash()
    states = run(hover, ControlTarget.hold_position(HOVER_P_NED_M), 3.0)
    assert states[10].v_ned_m_s[2] > 0.0
    assert hover.motors_01 == (0.0, 0.0, 0.0, 0.0)
    assert hover.state.crashed and hover.state.on_ground
    hover.reset(VehicleState.at_rest(np.zeros(3), 0.0))
    assert not hover.state.crashed
    run(hover, ControlTarget.hold_position(HOVER_P_NED_M), 3.0)
    assert hover.state.p_ned_m[2] < -2.0


def test_rates_mode_follows_body_rates() -> None:
    q = Quadrotor(state=VehicleState.at_rest(np.array([0.0, 0.0, -20.0]), 0.0))
    run(q, ControlTarget.rates(np.array([1.0, 0.0, 0.0]), q.params.hover_thrust_01), 0.3)
    roll, pitch, _ = q.state.euler_rad
    assert 0.15 < roll < 0.35  # right side down, about 1 rad/s x 0.3 s less the rate-loop lag
    assert abs(pitch) < 1e-6
    run(q, ControlTarget.rates(np.zeros(3), q.params.hover_thrust_01), 1.0)
    assert np.linalg.norm(q.state.w_frd_rad_s) < 0.05
    assert q.state.v_ned_m_s[1] > 0.5  # the tilted thrust pushes it east


def test_upset_recovers_to_level_hold() -> None:
    st = VehicleState(
        t_s=0.0,
        p_ned_m=np.array([0.0, 0.0, -20.0]),
        v_ned_m_s=np.array([3.0, 0.0, 0.0]),
        a_ned_m_s2=np.zeros(3),
        q_ned_frd=matrix_to_quat(euler_to_matrix(1.0, 0.3, 0.5)),
        w_frd_rad_s=np.array([3.0, -2.0, 1.0]),
        on_ground=False,
    )
    q = Quadrotor(state=st)
    run(q, ControlTarget.hold_position(np.array([0.0, 0.0, -20.0]), 0.0), 8.0)
    assert np.linalg.norm(q.state.p_ned_m - np.array([0.0, 0.0, -20.0])) < 0.15
    assert max(abs(a) for a in q.state.euler_rad) < 0.01


def _scripted_flight() -> list[VehicleState]:
    q = Quadrotor()
    out = run(q, ControlTarget.hold_position(HOVER_P_NED_M, 0.0), 3.0)
    out += run(q, ControlTarget.velocity(np.array([1.0, -0.5, 0.2]), yaw_rate_rad_s=0.3), 2.0)
    out += run(q, ControlTarget.rates(np.array([0.2, -0.1, 0.0]), 0.45), 0.5)
    out += run(q, ControlTarget.hold_position(np.array([2.0, 1.0, 0.4])), 3.0)
    return out


def test_two_runs_are_bit_identical() -> None:
    a, b = _scripted_flight(), _scripted_flight()
    assert len(a) == len(b)
    for sa, sb in zip(a, b, strict=True):
        for name in ("p_ned_m", "v_ned_m_s", "a_ned_m_s2", "q_ned_frd", "w_frd_rad_s"):
            assert getattr(sa, name).tobytes() == getattr(sb, name).tobytes()
        assert (sa.t_s, sa.on_ground, sa.crashed) == (sb.t_s, sb.on_ground, sb.crashed)
    assert a[-1].on_ground  # the last target was below ground: it landed


def test_each_step_hands_out_a_fresh_state(hover: Quadrotor) -> None:
    before = hover.state
    p_before = before.p_ned_m.copy()
    hover.step(ControlTarget.velocity(np.array([3.0, 0.0, 0.0])))
    assert hover.state is not before
    assert np.array_equal(before.p_ned_m, p_before)
    assert hover.state.t_s == pytest.approx(before.t_s + hover.dt_s)


def test_a_reader_thread_never_sees_a_half_made_state(hover: Quadrotor) -> None:
    """The sim thread ticks while the endpoint and tests read ``state`` from others.

    CI once read a state whose fields were not yet set (AttributeError on v_ned_m_s);
    a tiny switch interval makes the threads interleave inside ``step``.
    """
    target = ControlTarget.velocity(np.array([1.0, 0.0, 0.0]))
    done = threading.Event()
    half_made: list[str] = []

    def tick() -> None:
        for _ in range(20_000):
            hover.step(target)
        done.set()

    old = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        t = threading.Thread(target=tick)
        t.start()
        while not done.is_set():
            st = hover.state
            for name in ("t_s", "p_ned_m", "v_ned_m_s", "q_ned_frd", "w_frd_rad_s", "crashed"):
                if not hasattr(st, name):
                    half_made.append(name)
        t.join()
    finally:
        sys.setswitchinterval(old)
    assert not half_made, half_made[:5]


def test_invalid_inputs_name_the_field() -> None:
    with pytest.raises(ValueError, match="rate_hz"):
        QuadParams(rate_hz=100.0)
    with pytest.raises(ValueError, match="thrust_to_weight"):
        QuadParams(thrust_to_weight=0.9)
    with pytest.raises(ValueError, match="mode"):
        ControlTarget(mode="offboard")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="p_ned_m"):
        ControlTarget(mode="setpoint", p_ned_m=np.zeros(2))
    with pytest.raises(ValueError, match="v_ned_m_s"):
        ControlTarget.velocity(np.array([np.inf, 0.0, 0.0]))
    with pytest.raises(ValueError, match="q_ned_frd"):
        VehicleState(0.0, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(4), np.zeros(3))


def test_step_timing(hover: Quadrotor) -> None:
    target = ControlTarget.velocity(np.array([1.0, 0.5, 0.0]), yaw_rate_rad_s=0.2)
    n = 2500
    t0 = time.perf_counter()
    for _ in range(n):
        hover.step(target)
    us_per_step = (time.perf_counter() - t0) / n * 1e6
    print(
        f"Quadrotor.step: {us_per_step:.1f} us/step ({1e6 / us_per_step / 250.0:.0f}x real time at 250 Hz)"
    )
    assert np.linalg.norm(hover.state.v_ned_m_s - np.array([1.0, 0.5, 0.0])) < 0.1
