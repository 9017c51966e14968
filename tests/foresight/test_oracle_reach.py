"""The reach oracle: the path it plans, and its subgoals from a real simulated arm agent (its
own process, loopback Zenoh): views along the path to the pre-grasp pose that stop changing
on arrival, and the final-image baseline's true final view.

Zenoh TCP 18090-18099 on 127.0.0.1 belong to this module.
"""

from __future__ import annotations

import asyncio
import dataclasses
import math
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from i2s_flight.app.embedded_agent import PORTS_ENV, AgentOptions, EmbeddedAgent
from i2s_flight.foresight.base import ForesightError, Observation, subgoal_difference
from i2s_flight.foresight.oracle_reach import (
    ReachFinalImage,
    ReachOracle,
    reach_path,
    rotation_angle,
    transform_from,
)
from i2s_flight.frames import make_transform, quat_to_matrix
from i2s_flight.link import keys
from i2s_flight.link.codec import decode_frame
from i2s_flight.link.config import ZenohSettings, open_session
from i2s_flight.types import Frame, Intrinsics, Pose

PORTS = "18090-18099"


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def test_path_is_straight_even_and_ends_on_the_goal() -> None:
    T0 = make_transform(np.eye(3), np.array([0.0, 0.0, 0.5]))
    T1 = make_transform(_rot_z(0.5), np.array([0.3, 0.0, 0.5]))
    # 0.3 m in <= 0.1 m steps (3) vs 0.5 rad in <= 0.2 rad steps (3): three waypoints.
    path = reach_path(T0, T1, step_m=0.1, step_rad=0.2)
    assert len(path) == 3
    np.testing.assert_array_equal(path.waypoints[-1], T1)
    steps = [
        np.linalg.norm(b[:3, 3] - a[:3, 3])
        for a, b in zip((T0, *path.waypoints), path.waypoints, strict=False)
    ]
    np.testing.assert_allclose(steps, 0.1, atol=1e-9)
    for W in path.waypoints:
        assert abs(W[1, 3]) < 1e-12 and abs(W[2, 3] - 0.5) < 1e-12  # on the line
    turns = [
        rotation_angle(a[:3, :3], b[:3, :3])
        for a, b in zip((T0, *path.waypoints), path.waypoints, strict=False)
    ]
    np.testing.assert_allclose(turns, 0.5 / 3, atol=1e-6)
    # The rotation decides when it needs more steps than the translation.
    assert len(reach_path(T0, T1, step_m=0.1, step_rad=0.05)) == 10
    # Progress along the path: 0 at the start, 1 at the goal, in between at a waypoint.
    assert path.progress(T0) == 0.0 and path.progress(T1) == 1.0
    assert path.progress(path.waypoints[0]) == pytest.approx(1 / 3, abs=0.01)


def test_bad_inputs_are_refused_naming_them() -> None:
    with pytest.raises(ValueError, match="step_m and step_rad must be > 0"):
        reach_path(np.eye(4), np.eye(4), step_m=0.0)
    with pytest.raises(ValueError, match=r"world.T_base_cam_goal: expected 16 numbers"):
        transform_from([1.0, 2.0], "world.T_base_cam_goal")
    with pytest.raises(ValueError, match="not a finite rigid transform"):
        transform_from([2.0] * 16, "T")
    with pytest.raises(ValueError, match="lead: expected an integer >= 1"):
        ReachOracle(session=object(), lead=0)


# --- against the simulated agent ------------------------------------------------------------


@pytest.fixture(scope="module")
def agent() -> Iterator[EmbeddedAgent]:
    mp = pytest.MonkeyPatch()
    mp.setenv(PORTS_ENV, PORTS)
    a = EmbeddedAgent(AgentOptions(task="red_cube", seed=4, size=64, clock="realtime", rate_hz=20))
    try:
        a.start()
        yield a
    finally:
        a.stop()
        mp.undo()


@pytest.fixture()
def session(agent: EmbeddedAgent) -> Iterator[Any]:
    s = open_session(ZenohSettings.client(agent.zenoh_endpoint))
    try:
        yield s
    finally:
        s.close()


def _wrist_frame(session: Any, timeout_s: float = 5.0) -> Frame:
    """One live wrist frame from the agent's stream."""
    got: list[bytes] = []
    sub = session.declare_subscriber(
        keys.camera("xarm", "wrist"), lambda s: got.append(s.payload.to_bytes())
    )
    try:
        for _ in range(int(timeout_s / 0.02)):
            if got:
                return decode_frame(got[-1])
            time.sleep(0.02)
    finally:
        sub.undeclare()
    raise AssertionError("no wrist frame from the agent")


def _T(frame: Frame) -> np.ndarray:
    assert frame.pose_true is not None
    return make_transform(quat_to_matrix(frame.pose_true.q_wxyz), frame.pose_true.p_m)


async def test_oracle_walks_the_path_and_stops_changing_at_the_pre_grasp_view(session: Any) -> None:
    oracle = ReachOracle(session=session, step_m=0.05, step_rad=0.1)
    frame = _wrist_frame(session)
    s0 = await oracle.imagine(Observation(frame), "reach the red cube")
    path = oracle.path
    assert path is not None and len(path) >= 3, "a 15-30 cm reach in 5 cm steps"
    assert oracle.goal is not None
    np.testing.assert_allclose(path.waypoints[-1], oracle.goal)
    # The first subgoal is the view at the first waypoint (rendered there by the agent).
    assert s0.info["waypoint"] == 0 and not s0.info["final"] and s0.info["privileged"]
    assert s0.rgb.shape == frame.rgb.shape and s0.pose_true is not None
    np.testing.assert_allclose(_T_of_pose(s0), path.waypoints[0], atol=1e-6)
    # Asked again from the same place: the next waypoint (never the same view twice).
    s1 = await oracle.imagine(Observation(frame), "reach the red cube")
    assert s1.info["waypoint"] == 1 and subgoal_difference(s0, s1) > 0
    # At the pre-grasp pose: the final view, and the same one again (eps_p's zero).
    at_goal = await oracle._view(len(path) - 1)
    obs_goal = Observation(_with_pose(frame, at_goal))
    f1 = await oracle.imagine(obs_goal, "")
    f2 = await oracle.imagine(obs_goal, "")
    assert f1.info["final"] and f2.info["final"]
    assert f1.rgb is f2.rgb and subgoal_difference(f1, f2) == 0.0
    # A new episode forgets the path.
    oracle.reset()
    assert oracle.path is None and oracle.goal is None


def _T_of_pose(subgoal: Any) -> np.ndarray:
    p = subgoal.pose_true
    return make_transform(quat_to_matrix(p.q_wxyz), p.p_m)


def _with_pose(frame: Frame, other: Frame) -> Frame:
    return dataclasses.replace(frame, pose_true=other.pose_true)


async def test_final_image_is_the_view_at_the_pre_grasp_pose_every_time(session: Any) -> None:
    frame = _wrist_frame(session)
    final = ReachFinalImage(session=session)
    a = await final.imagine(Observation(frame), "")
    b = await final.imagine(Observation(frame), "")
    assert a.rgb is b.rgb and a.info["final"]
    oracle = ReachOracle(session=session)
    await oracle.imagine(Observation(frame), "")
    assert oracle.path is not None
    view = await oracle._view(len(oracle.path) - 1)
    assert subgoal_difference(a.rgb, view.rgb) == 0.0
    np.testing.assert_allclose(_T_of_pose(a), oracle.goal, atol=1e-6)


async def test_the_oracle_is_privileged_it_needs_the_true_pose(session: Any) -> None:
    frame = dataclasses.replace(_wrist_frame(session), pose_true=None)
    with pytest.raises(ForesightError, match="no pose_true"):
        await ReachOracle(session=session).imagine(Observation(frame), "")


async def test_no_agent_means_a_timeout_naming_the_key() -> None:
    s = open_session(ZenohSettings.client("tcp/127.0.0.1:18099"))  # nobody listens there
    try:
        oracle = ReachOracle(session=s, robot="nobody", timeout_s=0.3)
        pose = Pose(np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), "base", "cam_wrist")
        frame = Frame(
            np.zeros((8, 8, 3), np.uint8), 0.0, Intrinsics.from_fov(8, 8, 60.0), pose_true=pose
        )
        with pytest.raises(ForesightError, match=r"i2s/nobody/world"):
            await asyncio.wait_for(oracle.imagine(Observation(frame), ""), 5.0)
    finally:
        s.close()
