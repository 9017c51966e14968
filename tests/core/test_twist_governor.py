"""The 6-DoF twist governor (``i2s_flight.safety.govern_twist``): pure, total, and what it
promises: speeds within limits with the direction kept, NaN refused, changes slew-limited,
a stop at once."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from i2s_flight.safety import TWIST_REASONS, TwistLimits, TwistLimitsError, govern_twist
from i2s_flight.types import Twist

LIM = TwistLimits(
    max_speed_m_s=0.1, max_rate_rad_s=0.5, max_accel_m_s2=1.0, max_ang_accel_rad_s2=2.0
)
TOL = 1e-9


def tw(*v6: float) -> Twist:
    return Twist.from_vector(np.array(v6, dtype=float), "camera")


def test_within_limits_passes_unchanged() -> None:
    req = tw(0.05, 0, 0, 0, 0.1, 0)
    out, reasons = govern_twist(req, None, 0.033, LIM)
    assert out is req and reasons == ()


def test_speed_limit_scales_the_whole_twist_keeping_its_direction() -> None:
    req = tw(0.3, 0.0, 0.4, 0.2, 0.0, 0.0)  # |v| = 0.5: five times the limit
    out, reasons = govern_twist(req, None, 0.033, LIM)
    assert reasons == ("speed",)
    assert np.linalg.norm(out.v_m_s) == pytest.approx(0.1)
    # One factor for all six components: the 6-D direction is the same.
    np.testing.assert_allclose(out.as_vector(), req.as_vector() / 5.0)


def test_rate_and_speed_both_bind_the_tighter_wins() -> None:
    req = tw(0.2, 0, 0, 0, 0, 2.0)  # speed x2, rate x4 over the limits
    out, reasons = govern_twist(req, None, 0.033, LIM)
    assert reasons == ("speed", "rate")
    np.testing.assert_allclose(out.as_vector(), req.as_vector() / 4.0)


def test_nan_gives_the_zero_twist() -> None:
    out, reasons = govern_twist(tw(0.01, math.nan, 0, 0, 0, 0), tw(0.05, 0, 0, 0, 0, 0), 0.1, LIM)
    assert reasons == ("nan",)
    assert not np.any(out.as_vector())


def test_slew_limits_the_change_from_the_previous_sent_twist() -> None:
    prev = tw(0, 0, 0, 0, 0, 0.0)
    prev_moving = tw(0.01, 0, 0, 0, 0, 0)
    out, reasons = govern_twist(tw(0.1, 0, 0, 0, 0, 0), prev_moving, 0.02, LIM)
    assert reasons == ("slew",)
    assert np.linalg.norm(out.v_m_s - prev_moving.v_m_s) == pytest.approx(1.0 * 0.02)
    # From a standstill too; dt = 0 (lockstep: the sim clock did not move) allows no change.
    out0, r0 = govern_twist(tw(0.1, 0, 0, 0, 0, 0), prev, 0.0, LIM)
    assert r0 == ("slew",) and not np.any(out0.as_vector())


def test_a_stop_is_never_slew_limited() -> None:
    out, reasons = govern_twist(Twist.zero(), tw(0.1, 0, 0, 0, 0, 0.5), 0.001, LIM)
    assert reasons == () and not np.any(out.as_vector())


def test_limits_refuse_bad_values_naming_the_field() -> None:
    with pytest.raises(
        TwistLimitsError, match=r"TwistLimits.max_rate_rad_s: must be finite and > 0, got -1.0"
    ):
        TwistLimits(max_rate_rad_s=-1.0)
    with pytest.raises(TwistLimitsError, match="max_speed_m_s: expected a number"):
        TwistLimits(max_speed_m_s="fast")  # type: ignore[arg-type]


finite = st.floats(-10, 10, allow_nan=False)
anything = st.one_of(finite, st.just(math.nan), st.just(math.inf))


@settings(max_examples=300, deadline=None)
@given(
    req=st.lists(anything, min_size=6, max_size=6),
    prev=st.one_of(st.none(), st.lists(finite, min_size=6, max_size=6)),
    dt=st.one_of(st.floats(-1, 1, allow_nan=False), st.just(math.nan)),
)
def test_output_is_finite_within_limits_slew_bounded_and_idempotent(
    req: list[float], prev: list[float] | None, dt: float
) -> None:
    previous = None if prev is None else tw(*prev)
    out, reasons = govern_twist(tw(*req), previous, dt, LIM)
    assert set(reasons) <= set(TWIST_REASONS)
    v = out.as_vector()
    assert np.all(np.isfinite(v))
    assert np.linalg.norm(v[:3]) <= LIM.max_speed_m_s + TOL
    assert np.linalg.norm(v[3:]) <= LIM.max_rate_rad_s + TOL
    if previous is not None and np.any(v):
        # Against the previous twist brought within the limits, as the governor does.
        p_clip, _ = govern_twist(previous, None, 0.0, LIM)
        d = v - p_clip.as_vector()
        step = max(dt, 0.0) if math.isfinite(dt) else 0.0
        assert np.linalg.norm(d[:3]) <= LIM.max_accel_m_s2 * step + 1e-7
        assert np.linalg.norm(d[3:]) <= LIM.max_ang_accel_rad_s2 * step + 1e-7
    again, reasons2 = govern_twist(out, None, 0.0, LIM)
    assert reasons2 == () and np.array_equal(again.as_vector(), v)
