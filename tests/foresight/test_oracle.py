"""The PRIVILEGED ``oracle`` foresight against a real SITL simulator over real Zenoh."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from i2s_flight.camera import CAMERAS
from i2s_flight.foresight import (
    FORESIGHTS,
    Foresight,
    ForesightError,
    ForesightTimeout,
    Observation,
    imagine_checked,
    subgoal_difference,
)
from i2s_flight.foresight.base import subgoal_motion
from i2s_flight.foresight.oracle import DoorGeometry, OracleForesight, camera_rotation, expert_path
from i2s_flight.frames import CameraMount, make_transform, quat_to_matrix
from i2s_flight.types import Frame, Pose
from tests.camera._sim import CAMERA, VEHICLE, endpoint, running_sim

PORT = 17710
PROMPT = "cross the door"
DOOR = DoorGeometry(center_ned_m=np.array([3.0, 0.3, -1.05]), width_m=1.0, height_m=2.1)


def _T(pose: Pose | None) -> np.ndarray:
    assert pose is not None
    return make_transform(quat_to_matrix(pose.q_wxyz), pose.p_m)


def _hover_start(yaw_rad: float = 0.0, p_ned_m=(0.1, 0.0, -1.2)) -> np.ndarray:
    T_body = make_transform(
        camera_rotation(yaw_rad, 0.0) @ CameraMount().T_body_cam[:3, :3].T, p_ned_m
    )
    return T_body @ CameraMount().T_body_cam


@pytest.fixture(scope="module")
def sim():
    with running_sim(PORT, 140, seed=4, width=96, height=72) as s:
        yield s


@pytest.fixture
async def oracle(sim):
    fs = FORESIGHTS.create(
        "oracle",
        door=sim.world.door.to_json(),  # what the app passes: plain numbers
        vehicle=VEHICLE,
        camera=CAMERA,
        endpoint=endpoint(PORT),
    )
    assert isinstance(fs, OracleForesight) and isinstance(fs, Foresight) and fs.privileged
    yield fs
    await fs.close()


async def _start_view(oracle: OracleForesight, T: np.ndarray) -> Frame:
    return await oracle.view_at(T)


def test_the_expert_path_ends_in_front_of_the_door_facing_it() -> None:
    T0 = _hover_start(yaw_rad=0.4, p_ned_m=(0.1, -0.5, -1.9))
    path = expert_path(T0, DOOR, spacing_m=0.4, standoff_m=1.0)
    end = path.waypoints[-1]
    # 1 m before the door centre, at the start height clipped 0.3 m inside the opening.
    np.testing.assert_allclose(end[:3, 3], [2.0, 0.3, -1.05 - 1.05 + 0.3], atol=1e-9)
    np.testing.assert_allclose(end[:3, 2], DOOR.normal_ned, atol=1e-9)  # optical axis
    positions = np.array([T[:3, 3] for T in path.waypoints])
    steps = np.linalg.norm(np.diff(np.vstack([T0[:3, 3], positions]), axis=0), axis=1)
    assert len(path) >= 6 and np.all(steps <= 0.41) and np.all(steps >= 0.3)
    assert np.all(np.diff(path.s_m) > 0) and np.all(np.diff(positions[:, 0]) > 0)
    for T in path.waypoints:
        R = T[:3, :3]
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-9)
        assert np.linalg.det(R) == pytest.approx(1.0)
        assert abs(R[2, 0]) < 1e-9  # no roll: image x stays horizontal
    # The first waypoint turns only part of the way from the start heading (0.4 rad).
    first_heading = math.atan2(path.waypoints[0][1, 2], path.waypoints[0][0, 2])
    assert 0.0 < first_heading < 0.4
    with pytest.raises(ValueError, match="outside the opening"):
        expert_path(T0, DOOR, end_down_m=-3.0)


def test_the_next_waypoint_is_ahead_of_the_true_pose_and_never_repeats_early() -> None:
    fs = OracleForesight(DOOR, timeout_s=0.5)  # no render here: no session is opened
    path = fs.plan(_hover_start())
    wp = [T[:3, 3] for T in path.waypoints]
    assert fs.next_index(_hover_start()[:3, 3]) == 0
    # Converged close to waypoint 2 (a little short of it): the next one is 3.
    short = wp[2] - 0.1 * (wp[2] - wp[1]) / np.linalg.norm(wp[2] - wp[1])
    assert fs.next_index(short) == 3
    assert len(path) == 5
    # The vehicle got ahead (past waypoint 2): skip to the one after.
    assert fs.next_index(wp[2] + np.array([0.05, 0.0, 0.0])) == 3
    # Fell back to the start after waypoint 2 was handed out: still the one after it.
    fs._last_index = 2
    assert fs.next_index(wp[0]) == 3
    fs._last_index = len(path) - 1
    assert fs.next_index(wp[0]) == len(path) - 1  # the end repeats


async def test_views_change_along_the_path_and_stop_changing_at_its_end(sim, oracle) -> None:
    start = await _start_view(oracle, _hover_start())
    assert start.pose_true is not None
    obs = Observation(start)
    subgoals = []
    for _ in range(12):
        sub = await imagine_checked(oracle, obs, PROMPT, timeout_s=5.0)
        subgoals.append(sub)
        if sub.info["final"] and len(subgoals) >= 2 and subgoals[-2].info["final"]:
            break
        # As if the servo had converged: the next observation is the view at the subgoal.
        obs = Observation(await oracle.view_at(_T(sub.pose_true)))
    assert oracle.path is not None
    n = len(oracle.path)
    assert [s.info["waypoint"] for s in subgoals] == [*range(n), n - 1]
    diffs = [subgoal_difference(a, b) for a, b in zip(subgoals, subgoals[1:], strict=False)]
    assert all(d > 500 for d in diffs[:-1]), diffs  # each subgoal a new view
    assert diffs[-1] == 0.0 and subgoals[-1].rgb is subgoals[-2].rgb  # eps_p: arrived
    for s in subgoals:
        assert s.source == "oracle" and s.info["privileged"] is True
        assert s.rgb.shape == start.rgb.shape
    np.testing.assert_allclose(_T(subgoals[-1].pose_true), oracle.path.waypoints[-1], atol=1e-9)


async def test_the_first_subgoal_is_a_step_along_the_path(sim, oracle) -> None:
    """Photometric error to the path's next rendered view: lower from the subgoal than
    from the start view."""
    start = await _start_view(oracle, _hover_start())
    first = await oracle.imagine(Observation(start), PROMPT)
    assert oracle.path is not None and first.info["waypoint"] == 0
    further = await oracle.view_at(oracle.path.waypoints[1])
    pe_start = subgoal_difference(start.rgb, further.rgb)
    pe_first = subgoal_difference(first.rgb, further.rgb)
    assert pe_first < pe_start, (pe_first, pe_start)


async def test_the_subgoal_says_the_camera_move_to_its_view(sim, oracle) -> None:
    """``subgoal_motion``: the move from the observation's true camera to the view's, in
    the observation camera's frame (what the align skill flies), as the warp editor says it."""
    start = await _start_view(oracle, _hover_start(yaw_rad=math.radians(20.0)))
    sub = await oracle.imagine(Observation(start), PROMPT)
    motion = subgoal_motion(sub)
    assert motion is not None
    T_rel = np.linalg.inv(_T(start.pose_true)) @ _T(sub.pose_true)
    np.testing.assert_allclose(motion.t_cam_m, T_rel[:3, 3], atol=1e-3)
    assert motion.t_cam_m[2] > 0.2  # forward, towards the door
    # Heading: the path turns the camera from 20 deg right of the door's normal towards it.
    R = T_rel[:3, :3]  # the new camera's forward axis, in the old camera (x right, z ahead)
    assert motion.dyaw_rad == pytest.approx(math.atan2(R[0, 2], R[2, 2]), abs=1e-3)
    assert motion.dyaw_rad < 0.0


async def test_a_frame_from_the_camera_stream_drives_the_oracle(sim, oracle) -> None:
    async with CAMERAS.create(
        "zenoh", vehicle=VEHICLE, camera=CAMERA, endpoint=endpoint(PORT)
    ) as cam:
        frame = await cam.latest(timeout_s=5.0)
    assert frame.pose_true is not None
    sub = await imagine_checked(oracle, Observation(frame), PROMPT, timeout_s=5.0)
    assert sub.rgb.shape == frame.rgb.shape and sub.stamp_s == frame.stamp_s
    assert oracle.path is not None
    # The path starts at the streamed pose: the vehicle on the ground at the spawn.
    np.testing.assert_allclose(oracle.path.curve_ned_m[0], frame.pose_true.p_m, atol=1e-9)
    oracle.reset()
    assert oracle.path is None


async def test_the_oracle_refuses_frames_without_a_true_pose(sim, oracle) -> None:
    start = await _start_view(oracle, _hover_start())
    blind = Frame(rgb=start.rgb, stamp_s=0.0, intrinsics=start.intrinsics)
    with pytest.raises(ForesightError, match="privileged"):
        await oracle.imagine(Observation(blind), PROMPT)


async def test_the_loop_keeps_running_while_the_oracle_waits(sim) -> None:
    """No simulator answers for 'ghost': the render keeps asking until its timeout, in a
    worker thread, while the event loop keeps ticking; then it fails typed."""
    fs = OracleForesight(DOOR, vehicle="ghost", endpoint=endpoint(PORT), timeout_s=0.6)
    frame = Frame(
        rgb=np.zeros((72, 96, 3), np.uint8),
        stamp_s=0.0,
        intrinsics=sim.config.camera.intrinsics,
        pose_true=Pose(_hover_start()[:3, 3], np.array([0.5, 0.5, 0.5, 0.5])),
    )
    ticks = 0

    async def servo_ticks() -> None:
        nonlocal ticks
        while True:
            await asyncio.sleep(0.01)
            ticks += 1

    try:
        async with asyncio.TaskGroup() as tg:
            ticker = tg.create_task(servo_ticks())
            with pytest.raises(ForesightTimeout, match="no reply within 0.6 s"):
                await imagine_checked(fs, Observation(frame), PROMPT, timeout_s=5.0)
            assert ticks >= 30  # ~60 expected in 0.6 s; a blocked loop gives 0
            # A deadline shorter than the render's: the caller's timeout, typed, and the
            # backend is usable afterwards (cancellation-safe).
            with pytest.raises(ForesightTimeout, match="no subgoal within 0.2 s"):
                await imagine_checked(fs, Observation(frame), PROMPT, timeout_s=0.2)
            ticker.cancel()
    finally:
        await fs.close()


async def test_a_cancelled_imagine_leaves_the_oracle_usable(sim, oracle) -> None:
    start = await _start_view(oracle, _hover_start())
    task = asyncio.create_task(oracle.imagine(Observation(start), PROMPT))
    await asyncio.sleep(0)
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    sub = await oracle.imagine(Observation(start), PROMPT)
    assert sub.info["waypoint"] == 0  # the cancelled call did not advance the path
