"""The arm agent's safety layer: timeouts on both clocks, NaN, speed limits that keep the
direction, the workspace box, twist frames; plus a property test that nothing gets past it."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from i2s_flight.frames import euler_to_matrix, make_transform
from manipulation.agent_safety import (
    ANGULAR_LIMIT,
    LINEAR_LIMIT,
    NO_COMMAND,
    NOT_FINITE,
    TIMEOUT,
    AgentLimits,
    camera_twist,
    command_is_stale,
    govern_twist,
    hold_workspace,
    limit_speed,
)

LIMITS = AgentLimits()
DT = 1.0 / 30.0
# A camera looking straight down in the middle of the box: cam x = base -y, cam z = base -z.
R_DOWN = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
T_MID = make_transform(R_DOWN, np.array([0.4, 0.0, 0.4]))


def govern(v, T=T_MID, age_wall=0.0, age_clock=0.0, limits=LIMITS):
    return govern_twist(
        None if v is None else np.asarray(v, dtype=float),
        age_wall_s=age_wall,
        age_clock_s=age_clock,
        dt_s=DT,
        T_base_cam=T,
        limits=limits,
    )


def test_a_fresh_command_within_limits_goes_through_unchanged():
    v = [0.05, -0.02, 0.03, 0.1, 0.0, -0.2]
    out = govern(v)
    np.testing.assert_array_equal(out.v_cam, v)
    assert out.reasons == () and not out.stopped


def test_no_command_or_a_stale_one_stops():
    assert govern(None).reasons == (NO_COMMAND,) and govern(None).stopped
    v = [0.05, 0, 0, 0, 0, 0]
    # Fresh enough for one more tick on both clocks: applied.
    assert not govern(v, age_wall=0.3 - DT, age_clock=0.0).stopped
    # Too old on the wall clock, or on the agent clock alone: stopped.
    for wall, clock in [(0.3 - DT + 1e-6, 0.0), (0.0, 0.3 - DT + 1e-6), (5.0, 5.0)]:
        out = govern(v, age_wall=wall, age_clock=clock)
        assert out.stopped and out.reasons == (TIMEOUT,), (wall, clock)
    assert command_is_stale(float("nan"), 0.0, DT, 0.3)


def test_not_finite_stops():
    for bad in (np.nan, np.inf, -np.inf):
        out = govern([0.01, 0, 0, 0, bad, 0])
        assert out.stopped and out.reasons == (NOT_FINITE,)


def test_speed_limits_scale_uniformly_and_keep_the_direction():
    v = np.array([0.3, 0.4, 0.0, 0.1, 0.0, 0.0])  # 0.5 m/s: 3.33 x over
    out, reasons = limit_speed(v, LIMITS)
    assert reasons == (LINEAR_LIMIT,)
    assert np.linalg.norm(out[:3]) == pytest.approx(0.15)
    np.testing.assert_allclose(out / np.linalg.norm(out), v / np.linalg.norm(v))
    v = np.array([0.01, 0.0, 0.0, 0.0, 2.0, 0.0])  # 2 rad/s: 4 x over
    out, reasons = limit_speed(v, LIMITS)
    assert reasons == (ANGULAR_LIMIT,)
    np.testing.assert_allclose(out, v / 4.0)
    out, reasons = limit_speed(np.array([1.5, 0, 0, 0, 0, 5.0]), LIMITS)  # both: the tighter
    assert reasons == (LINEAR_LIMIT, ANGULAR_LIMIT)
    np.testing.assert_allclose(out, [0.15, 0, 0, 0, 0, 0.5])


def test_workspace_stops_only_the_outward_component():
    # 1 mm under the floor of the box's z = 0.05 wall after this tick if we go on down.
    T = make_transform(R_DOWN, np.array([0.4, 0.0, 0.051]))
    v_down_and_sideways = np.array([0.1, 0.0, 0.1, 0.0, 0.0, 0.3])  # cam z = base -z
    out, reasons = hold_workspace(v_down_and_sideways, T, DT, LIMITS)
    assert reasons == ("workspace_z_min",)
    v_base = R_DOWN @ out[:3]
    assert T[2, 3] + v_base[2] * DT == pytest.approx(0.05)  # reaches the wall, not beyond
    assert v_base[1] == pytest.approx(-0.1)  # cam x (base -y) untouched
    np.testing.assert_array_equal(out[3:], v_down_and_sideways[3:])  # turning is not motion
    # Already outside: only back inward may go.
    T_out = make_transform(R_DOWN, np.array([0.8, 0.0, 0.4]))  # beyond x max 0.75
    out, reasons = hold_workspace(np.array([0.0, -0.1, 0.0, 0, 0, 0]), T_out, DT, LIMITS)
    assert reasons == ("workspace_x_max",) and (R_DOWN @ out[:3])[0] == 0.0
    out, reasons = hold_workspace(np.array([0.0, 0.1, 0.0, 0, 0, 0]), T_out, DT, LIMITS)
    assert reasons == () and (R_DOWN @ out[:3])[0] == pytest.approx(-0.1)


def test_twist_frames():
    T_tool_cam = make_transform(euler_to_matrix(0.1, -0.2, 0.3), np.array([0.07, 0.0, 0.1]))
    T_base_cam = make_transform(euler_to_matrix(2.0, 0.4, -1.0), np.array([0.4, 0.1, 0.3]))
    v = np.array([0.01, 0.02, -0.03, 0.1, -0.2, 0.3])
    np.testing.assert_array_equal(camera_twist("camera", v, T_tool_cam, T_base_cam), v)
    # A tool twist: the camera point moves with v_tool + w x r (r: tool -> camera origin).
    v_cam = camera_twist("tool", v, T_tool_cam, T_base_cam)
    R, r = T_tool_cam[:3, :3], T_tool_cam[:3, 3]
    np.testing.assert_allclose(R @ v_cam[3:], v[3:], atol=1e-12)
    np.testing.assert_allclose(R @ v_cam[:3], v[:3] + np.cross(v[3:], r), atol=1e-12)
    # A base-axes twist of the camera: the same vectors in camera axes.
    v_cam = camera_twist("base", v, T_tool_cam, T_base_cam)
    np.testing.assert_allclose(T_base_cam[:3, :3] @ v_cam[:3], v[:3], atol=1e-12)
    np.testing.assert_allclose(T_base_cam[:3, :3] @ v_cam[3:], v[3:], atol=1e-12)
    with pytest.raises(ValueError, match="twist frame: expected camera, tool or base, got 'ned'"):
        camera_twist("ned", v, T_tool_cam, T_base_cam)


@pytest.mark.parametrize(
    "kwargs,match",
    [
        (
            {"max_linear_m_s": 0.0},
            r"AgentLimits.max_linear_m_s: expected a finite number > 0, got 0.0",
        ),
        ({"max_angular_rad_s": float("nan")}, r"AgentLimits.max_angular_rad_s: .* got nan"),
        ({"command_timeout_s": -1}, r"AgentLimits.command_timeout_s: .* got -1"),
        ({"workspace_min_m": (0.0, 0.0)}, r"AgentLimits.workspace_min_m: expected 3 finite"),
        (
            {"workspace_min_m": (0.0, 0.0, 0.9)},
            r"AgentLimits.workspace: z min 0.9 must be below max 0.8",
        ),
    ],
)
def test_bad_limits_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        AgentLimits(**kwargs)


_finite = st.floats(-10.0, 10.0, allow_nan=False)


@settings(max_examples=400, deadline=None)
@given(
    v=st.lists(st.one_of(_finite, st.sampled_from([np.nan, np.inf])), min_size=6, max_size=6),
    p=st.lists(st.floats(-1.0, 1.5), min_size=3, max_size=3),
    rpy=st.lists(st.floats(-3.1, 3.1), min_size=3, max_size=3),
    age=st.floats(0.0, 1.0),
)
def test_nothing_gets_past_the_limits(v, p, rpy, age):
    T = make_transform(euler_to_matrix(*rpy), np.array(p))
    out = govern(v, T=T, age_wall=age, age_clock=age)
    assert np.all(np.isfinite(out.v_cam))
    assert np.linalg.norm(out.v_cam[:3]) <= LIMITS.max_linear_m_s + 1e-12
    assert np.linalg.norm(out.v_cam[3:]) <= LIMITS.max_angular_rad_s + 1e-12
    if age + DT > LIMITS.command_timeout_s:
        assert out.stopped
    # After the tick the camera is in the box, or no further out than it was on any axis.
    p_next = T[:3, 3] + T[:3, :3] @ out.v_cam[:3] * DT
    lo, hi = np.array(LIMITS.workspace_min_m), np.array(LIMITS.workspace_max_m)
    assert np.all(p_next >= np.minimum(lo, T[:3, 3]) - 1e-9)
    assert np.all(p_next <= np.maximum(hi, T[:3, 3]) + 1e-9)
