"""The safety governor: limits always hold, reasons are exact, the fence only lets you back in."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from i2s_flight.safety import (
    REASONS,
    GovernorResult,
    SafetyLimits,
    SafetyLimitsError,
    VehicleSnapshot,
    govern,
)
from i2s_flight.types import BodyVelocityCommand

TOL = 1e-9
OVERRIDES = {
    "nan",
    "stale",
    "telemetry_nan",
    "geofence_radius",
    "geofence_alt_max",
    "geofence_alt_min",
}
FENCE = {"geofence_radius", "geofence_alt_max", "geofence_alt_min"}

# ---------------------------------------------------------------------------- strategies

moderate = st.floats(-4.0, 4.0, allow_nan=False)
anything = st.floats(allow_nan=True, allow_infinity=True)  # includes +-1e308, nan, inf
component = st.one_of(moderate, moderate, moderate, anything)


@st.composite
def limits_st(draw: st.DrawFn) -> SafetyLimits:
    pos = st.floats(0.05, 5.0)
    radius = draw(st.floats(1.0, 30.0))
    max_alt = draw(st.floats(1.0, 10.0))
    return SafetyLimits(
        max_speed_xy_m_s=draw(pos),
        max_speed_up_m_s=draw(pos),
        max_speed_down_m_s=draw(pos),
        max_yaw_rate_rad_s=draw(pos),
        max_accel_m_s2=draw(pos),
        max_yaw_accel_rad_s2=draw(pos),
        geofence_radius_m=radius,
        min_alt_m=draw(st.floats(0.0, max_alt * 0.9)),
        max_alt_m=max_alt,
        fence_margin_m=draw(st.floats(0.0, radius * 0.5)),
    )


limits_any = st.one_of(st.just(SafetyLimits()), limits_st())


def cmd_st(
    elements: st.SearchStrategy[float] = component,
) -> st.SearchStrategy[BodyVelocityCommand]:
    return st.builds(
        BodyVelocityCommand,
        st.lists(elements, min_size=3, max_size=3).map(np.array),
        elements,
    )


@st.composite
def vehicle_st(draw: st.DrawFn, finite: bool = False) -> VehicleSnapshot:
    el = st.floats(-25.0, 25.0) if finite else st.one_of(st.floats(-25.0, 25.0), anything)
    p = draw(st.lists(el, min_size=3, max_size=3))
    v = draw(st.lists(st.floats(-3.0, 3.0) if finite else el, min_size=3, max_size=3))
    yaw = draw(st.floats(-10.0, 10.0) if finite else el)
    return VehicleSnapshot(np.array(p), yaw, np.array(v), draw(st.booleans()))


dt_any = st.one_of(st.floats(0.0, 0.5), st.floats(allow_nan=True, allow_infinity=True))


@st.composite
def legal_cmd(draw: st.DrawFn, limits: SafetyLimits) -> BodyVelocityCommand:
    """A command strictly inside the speed limits."""
    ang = draw(st.floats(-math.pi, math.pi))
    sp = draw(st.floats(0.0, 0.99)) * limits.max_speed_xy_m_s
    vz = draw(st.floats(-0.99 * limits.max_speed_up_m_s, 0.99 * limits.max_speed_down_m_s))
    yaw = draw(st.floats(-0.99, 0.99)) * limits.max_yaw_rate_rad_s
    return BodyVelocityCommand(np.array([sp * math.cos(ang), sp * math.sin(ang), vz]), yaw)


# ---------------------------------------------------------------------------- helpers


def v_ned_xy(v_body: np.ndarray, yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * v_body[0] - s * v_body[1], s * v_body[0] + c * v_body[1]])


def same(a: BodyVelocityCommand, b: BodyVelocityCommand) -> bool:
    return bool(
        np.array_equal(a.v_level_frd_m_s, b.v_level_frd_m_s)
        and a.yaw_rate_rad_s == b.yaw_rate_rad_s
    )


def assert_within_limits(out: BodyVelocityCommand, limits: SafetyLimits) -> None:
    v, w = out.v_level_frd_m_s, out.yaw_rate_rad_s
    assert np.all(np.isfinite(v)) and math.isfinite(w)
    assert math.hypot(v[0], v[1]) <= limits.max_speed_xy_m_s + TOL
    assert -limits.max_speed_up_m_s - TOL <= v[2] <= limits.max_speed_down_m_s + TOL
    assert abs(w) <= limits.max_yaw_rate_rad_s + TOL


def at_rest(
    p: tuple[float, float, float], yaw: float = 0.0, in_air: bool = True
) -> VehicleSnapshot:
    return VehicleSnapshot(np.array(p, dtype=float), yaw, np.zeros(3), in_air)


HOME = at_rest((0.0, 0.0, -1.5))

# ---------------------------------------------------------------------------- properties


@settings(max_examples=150, deadline=None)
@given(
    cmd=cmd_st(),
    previous=st.one_of(st.none(), cmd_st()),
    dt=dt_any,
    vehicle=st.one_of(st.none(), vehicle_st()),
    limits=limits_any,
)
def test_output_is_finite_within_limits_and_reasons_are_exact(
    cmd: BodyVelocityCommand,
    previous: BodyVelocityCommand | None,
    dt: float,
    vehicle: VehicleSnapshot | None,
    limits: SafetyLimits,
) -> None:
    res = govern(cmd, previous, dt, vehicle, limits)
    assert isinstance(res, GovernorResult)
    assert_within_limits(res.command, limits)
    # Reasons are reported exactly when the sent command differs from the request.
    assert res.clipped == bool(res.reasons)
    assert res.clipped == (not same(res.command, cmd))
    assert set(res.reasons) <= set(REASONS)
    assert len(set(res.reasons)) == len(res.reasons)
    assert list(res.reasons) == sorted(res.reasons, key=REASONS.index)


@settings(max_examples=100, deadline=None)
@given(data=st.data(), limits=limits_any, vehicle=vehicle_st(finite=True), dt=st.floats(0.0, 0.3))
def test_slew_is_respected_unless_the_fence_overrides(
    data: st.DataObject, limits: SafetyLimits, vehicle: VehicleSnapshot, dt: float
) -> None:
    previous = data.draw(legal_cmd(limits))
    cmd = data.draw(cmd_st(st.floats(-4.0, 4.0)))
    res = govern(cmd, previous, dt, vehicle, limits)
    assume(not (set(res.reasons) & OVERRIDES))
    dv = res.command.v_level_frd_m_s - previous.v_level_frd_m_s
    assert np.linalg.norm(dv) <= limits.max_accel_m_s2 * dt + TOL
    dw = res.command.yaw_rate_rad_s - previous.yaw_rate_rad_s
    assert abs(dw) <= limits.max_yaw_accel_rad_s2 * dt + TOL


@settings(max_examples=150, deadline=None)
@given(
    cmd=cmd_st(),
    previous=st.one_of(st.none(), cmd_st()),
    dt=dt_any,
    vehicle=vehicle_st(finite=True),
    limits=limits_any,
)
def test_at_or_beyond_the_fence_nothing_moves_further_out(
    cmd: BodyVelocityCommand,
    previous: BodyVelocityCommand | None,
    dt: float,
    vehicle: VehicleSnapshot,
    limits: SafetyLimits,
) -> None:
    out = govern(cmd, previous, dt, vehicle, limits).command.v_level_frd_m_s
    p, m = vehicle.p_ned_m, limits.fence_margin_m
    r = math.hypot(p[0], p[1])
    if r >= limits.geofence_radius_m - m and r > 0:
        outward = v_ned_xy(out, vehicle.yaw_rad) @ (p[:2] / r)
        assert outward <= TOL
    if vehicle.alt_m >= limits.max_alt_m - m:
        assert out[2] >= -TOL  # no climbing
    if vehicle.in_air and vehicle.alt_m <= limits.min_alt_m + m:
        assert out[2] <= TOL  # no sinking


@settings(max_examples=100, deadline=None)
@given(data=st.data(), limits=limits_any, dt=st.floats(0.0, 0.3), with_previous=st.booleans())
def test_an_already_legal_command_is_sent_unchanged(
    data: st.DataObject, limits: SafetyLimits, dt: float, with_previous: bool
) -> None:
    cmd = data.draw(legal_cmd(limits))
    previous = None
    if with_previous:
        # A previous command within one slew step of cmd (and within the speed limits).
        frac = data.draw(st.floats(0.0, 0.99))
        dv = data.draw(st.lists(st.floats(-1, 1), min_size=3, max_size=3).map(np.array))
        n = np.linalg.norm(dv)
        dv = dv / n * frac * limits.max_accel_m_s2 * dt if n > 0 else dv * 0
        prev_v, prev_w = cmd.v_level_frd_m_s - dv, cmd.yaw_rate_rad_s
        previous = BodyVelocityCommand(prev_v, prev_w)
        # Keep previous inside the limits too (else it is clipped before the slew test).
        assume(math.hypot(prev_v[0], prev_v[1]) <= limits.max_speed_xy_m_s)
        assume(-limits.max_speed_up_m_s <= prev_v[2] <= limits.max_speed_down_m_s)
    # Well inside the fence: at home, halfway up the altitude band.
    alt = 0.5 * (limits.min_alt_m + limits.max_alt_m)
    vehicle = at_rest((0.0, 0.0, -alt))
    assume(alt - limits.fence_margin_m > limits.min_alt_m + limits.fence_margin_m)
    res = govern(cmd, previous, dt, vehicle, limits)
    assert res.reasons == ()
    assert not res.clipped
    assert same(res.command, cmd)


@settings(max_examples=150, deadline=None)
@given(
    cmd=cmd_st(),
    previous=st.one_of(st.none(), cmd_st()),
    dt=dt_any,
    vehicle=vehicle_st(finite=True),
    limits=limits_any,
)
def test_governing_twice_changes_nothing_more(
    cmd: BodyVelocityCommand,
    previous: BodyVelocityCommand | None,
    dt: float,
    vehicle: VehicleSnapshot,
    limits: SafetyLimits,
) -> None:
    first = govern(cmd, previous, dt, vehicle, limits)
    # The fence and the holds override the slew, so re-governing such a result may slew it again:
    # compare against no previous command in that case.
    prev2 = None if set(first.reasons) & OVERRIDES else previous
    if prev2 is None:
        first = govern(cmd, None, dt, vehicle, limits)
    second = govern(first.command, prev2, dt, vehicle, limits)
    assert second.reasons == ()
    assert same(second.command, first.command)


# ---------------------------------------------------------------------------- examples


def test_nan_or_inf_anywhere_holds() -> None:
    for v, w in [((math.nan, 0, 0), 0.0), ((0, math.inf, 0), 0.0), ((0, 0, 0), -math.inf)]:
        res = govern(BodyVelocityCommand(np.array(v, float), w), None, 0.05, HOME, SafetyLimits())
        assert res.reasons == ("nan",)
        assert np.array_equal(res.command.v_level_frd_m_s, np.zeros(3))
        assert res.command.yaw_rate_rad_s == 0.0


def test_no_telemetry_holds_and_a_hold_passes_unchanged() -> None:
    moving = BodyVelocityCommand(np.array([0.3, 0.0, 0.0]), 0.1)
    assert govern(moving, None, 0.05, None, SafetyLimits()).reasons == ("stale",)
    bad = VehicleSnapshot(np.array([0.0, math.nan, -1.0]), 0.0, np.zeros(3), True)
    res = govern(moving, None, 0.05, bad, SafetyLimits())
    assert res.reasons == ("telemetry_nan",)
    assert np.array_equal(res.command.v_level_frd_m_s, np.zeros(3))
    hold = BodyVelocityCommand.hold()
    assert govern(hold, None, 0.05, None, SafetyLimits()).reasons == ()


def test_speed_limits_keep_direction() -> None:
    lim = SafetyLimits()
    res = govern(BodyVelocityCommand(np.array([3.0, 4.0, -2.0]), 5.0), None, 0.1, HOME, lim)
    assert res.reasons == ("speed_xy", "speed_up", "yaw_rate")
    np.testing.assert_allclose(res.command.v_level_frd_m_s, [0.6, 0.8, -0.5])
    assert res.command.yaw_rate_rad_s == pytest.approx(0.8)
    res = govern(BodyVelocityCommand(np.array([0.0, 0.0, 2.0]), -5.0), None, 0.1, HOME, lim)
    assert res.reasons == ("speed_down", "yaw_rate")
    assert res.command.v_level_frd_m_s[2] == 0.5 and res.command.yaw_rate_rad_s == -0.8
    # Huge but finite values: clipped with their direction, no overflow.
    res = govern(BodyVelocityCommand(np.array([1e308, -1e308, 0.0]), 0.0), None, 0.1, HOME, lim)
    np.testing.assert_allclose(res.command.v_level_frd_m_s[:2], [math.sqrt(0.5), -math.sqrt(0.5)])


def test_slew_steps_toward_the_request() -> None:
    lim = SafetyLimits(max_accel_m_s2=1.0, max_yaw_accel_rad_s2=2.0)
    prev = BodyVelocityCommand(np.zeros(3), 0.0)
    res = govern(BodyVelocityCommand(np.array([0.8, 0.0, 0.0]), 0.5), prev, 0.1, HOME, lim)
    assert res.reasons == ("slew", "yaw_slew")
    np.testing.assert_allclose(res.command.v_level_frd_m_s, [0.1, 0.0, 0.0])
    assert res.command.yaw_rate_rad_s == pytest.approx(0.2)
    # A bad dt allows no change at all.
    for dt in (0.0, -1.0, math.nan, math.inf):
        res = govern(BodyVelocityCommand(np.array([0.8, 0, 0]), 0.0), prev, dt, HOME, lim)
        np.testing.assert_array_equal(res.command.v_level_frd_m_s, np.zeros(3))


def test_fence_radius_uses_yaw_only_rotation() -> None:
    lim = SafetyLimits(geofence_radius_m=10.0, fence_margin_m=0.5)
    # Vehicle 9.6 m east of home (inside the margin), facing east (yaw +90 deg).
    veh = at_rest((0.0, 9.6, -1.5), yaw=math.pi / 2)
    fwd = BodyVelocityCommand(np.array([0.5, 0.3, 0.1]), 0.0)  # forward = east = outward
    res = govern(fwd, None, 0.05, veh, lim)
    assert res.reasons == ("geofence_radius",)
    # East component removed; right (= south in NED, -north) and down kept.
    np.testing.assert_allclose(res.command.v_level_frd_m_s, [0.0, 0.3, 0.1], atol=1e-12)
    back = BodyVelocityCommand(np.array([-0.5, 0.3, 0.0]), 0.0)  # backward = west = inward
    assert govern(back, None, 0.05, veh, lim).reasons == ()
    # Facing north, "right" is east: outward.
    veh_n = at_rest((0.0, 9.6, -1.5), yaw=0.0)
    res = govern(BodyVelocityCommand(np.array([0.2, 0.5, 0.0]), 0.0), None, 0.05, veh_n, lim)
    np.testing.assert_allclose(res.command.v_level_frd_m_s, [0.2, 0.0, 0.0], atol=1e-12)
    # Well inside: nothing happens.
    assert govern(fwd, None, 0.05, at_rest((0.0, 9.0, -1.5), math.pi / 2), lim).reasons == ()


def test_fence_engages_earlier_by_the_stopping_distance() -> None:
    lim = SafetyLimits(geofence_radius_m=10.0, fence_margin_m=0.5, max_accel_m_s2=1.0)
    fwd = BodyVelocityCommand(np.array([0.5, 0.0, 0.0]), 0.0)
    # 9.0 m north: 0.5 m before the margin. At rest: allowed. Flying out at 1.2 m/s
    # (stopping distance 0.72 m): stopped.
    assert govern(fwd, None, 0.05, at_rest((9.0, 0.0, -1.5)), lim).reasons == ()
    fast = VehicleSnapshot(np.array([9.0, 0.0, -1.5]), 0.0, np.array([1.2, 0.0, 0.0]), True)
    assert govern(fwd, None, 0.05, fast, lim).reasons == ("geofence_radius",)


def test_altitude_band() -> None:
    lim = SafetyLimits(min_alt_m=0.3, max_alt_m=5.0, fence_margin_m=0.5)
    up = BodyVelocityCommand(np.array([0.0, 0.0, -0.4]), 0.0)
    down = BodyVelocityCommand(np.array([0.0, 0.0, 0.4]), 0.0)
    assert govern(up, None, 0.05, at_rest((0, 0, -4.6)), lim).reasons == ("geofence_alt_max",)
    assert govern(down, None, 0.05, at_rest((0, 0, -4.6)), lim).reasons == ()
    assert govern(down, None, 0.05, at_rest((0, 0, -0.7)), lim).reasons == ("geofence_alt_min",)
    assert govern(up, None, 0.05, at_rest((0, 0, -0.7)), lim).reasons == ()
    # The floor applies only in the air (so a takeoff or a landed vehicle is not blocked).
    assert govern(down, None, 0.05, at_rest((0, 0, 0.0), in_air=False), lim).reasons == ()


@pytest.mark.parametrize(
    ("kwargs", "field", "fragment"),
    [
        ({"max_speed_xy_m_s": -1.0}, "max_speed_xy_m_s", "must be > 0, got -1.0"),
        ({"max_accel_m_s2": 0.0}, "max_accel_m_s2", "must be > 0, got 0.0"),
        ({"max_alt_m": math.nan}, "max_alt_m", "must be finite, got nan"),
        ({"geofence_radius_m": math.inf}, "geofence_radius_m", "must be finite, got inf"),
        ({"fence_margin_m": -0.1}, "fence_margin_m", "must be >= 0, got -0.1"),
        ({"max_yaw_rate_rad_s": "fast"}, "max_yaw_rate_rad_s", "expected a number, got 'fast'"),
        ({"max_yaw_rate_rad_s": True}, "max_yaw_rate_rad_s", "expected a number, got True"),
        ({"min_alt_m": 6.0}, "min_alt_m", "must be < max_alt_m (5.0), got 6.0"),
        ({"fence_margin_m": 20.0}, "fence_margin_m", "must be < geofence_radius_m (15.0)"),
    ],
)
def test_limits_are_validated_with_field_and_value(
    kwargs: dict[str, object], field: str, fragment: str
) -> None:
    with pytest.raises(SafetyLimitsError) as err:
        SafetyLimits(**kwargs)  # type: ignore[arg-type]
    assert err.value.field == field
    assert f"SafetyLimits.{field}" in str(err.value)
    assert fragment in str(err.value)


def test_limits_accept_ints_as_floats() -> None:
    lim = SafetyLimits(max_speed_xy_m_s=2, min_alt_m=0)
    assert lim.max_speed_xy_m_s == 2.0 and isinstance(lim.max_speed_xy_m_s, float)
