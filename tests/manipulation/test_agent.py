"""The arm agent in its own process (``i2s-flight agent xarm --sim``, the real XArmSim) with
a core-side client in the test process over loopback Zenoh: frames, motion, queryables,
malformed payloads, the safety limits, and the stop when the link is lost.

Ports: 18000 (lockstep agent), 18001 (realtime agent), 18002 (parent-pid agent),
18003 (unprivileged agent).
"""

from __future__ import annotations

import os
import struct
import subprocess
import sys
import time

import numpy as np
import pytest
from typer.testing import CliRunner

from i2s_flight.link import keys
from i2s_flight.link.codec import encode_json, encode_pose, encode_twist
from i2s_flight.types import Intrinsics, Pose
from manipulation.poses import T_from_list, matrix_to_rotvec
from sitl.camera import T_from_pose, pose_from_T
from tests.manipulation._agent import AgentProcess, ArmClient, endpoint

DT = 1.0 / 30.0
V_MAX, W_MAX = 0.15, 0.5
Z_MIN = 0.25  # the lockstep agent's workspace floor (the default is 0.05)


@pytest.fixture(scope="module")
def lockstep_agent():
    agent = AgentProcess(
        ["--sim", "--listen", endpoint(18000), "--workspace", f"0.1,-0.5,{Z_MIN},0.75,0.5,0.8"]
    )
    agent.wait_ready()
    yield agent
    assert agent.stop() == 0, agent.output()
    assert "agent: stopped cleanly" in agent.output(), agent.output()


@pytest.fixture(scope="module")
def realtime_agent():
    agent = AgentProcess(["--sim", "--listen", endpoint(18001), "--clock", "realtime"])
    agent.wait_ready()
    yield agent
    assert agent.stop() == 0, agent.output()


def _T(frame) -> np.ndarray:
    return T_from_pose(frame.pose_true)


def _run_plan(client: ArmClient, plan: list[tuple[int, tuple | None]], timeout_s: float = 30.0):
    """Drive the lockstep client through ``plan``: (frames, twist) phases, one twist per
    wrist frame; returns the index of the frame that started each phase."""
    starts: list[int] = []
    seen = {"k": 0}
    bounds = np.cumsum([n for n, _ in plan])

    def twist_for(frame):
        k = seen["k"]
        seen["k"] += 1
        phase = int(np.searchsorted(bounds, k, side="right"))
        if phase >= len(plan):
            return None
        if k == (bounds[phase - 1] if phase else 0):
            starts.append(frame.index)
        twist = plan[phase][1]
        return (np.zeros(3), np.zeros(3), "camera") if twist is None else twist

    client.twist_for = twist_for
    client.lockstep = True
    client.wait_for("the plan", lambda: seen["k"] > bounds[-1] + 1, timeout_s)
    client.twist_for = None
    return starts


def _states_by_index(client: ArmClient) -> dict[int, dict]:
    return {s["frame_index"]: s for s in list(client.states)}


def _wrist_by_index(client: ArmClient) -> dict:
    return {f.index: f for _, f in list(client.frames["wrist"])}


def test_frames_arrive_on_both_cameras_with_K_and_pose_true(lockstep_agent):
    c = ArmClient(18000)
    try:
        c.wait_for("5 frames per camera", lambda: min(c.counts.values()) >= 5)
        wrist, over = c.latest("wrist"), c.latest("overhead")
        K = Intrinsics.from_fov(128, 128, 60.0)
        for f, child in ((wrist, "cam_wrist"), (over, "cam_overhead")):
            assert f.intrinsics == K and f.rgb.shape == (128, 128, 3)
            assert f.rgb.std() > 5.0  # a scene, not a blank
            assert f.pose_true is not None
            assert (f.pose_true.parent, f.pose_true.child) == ("base", child)
        world = c.world()
        np.testing.assert_allclose(_T(over), T_from_list(world["T_base_overhead"]), atol=1e-9)
        # The wrist frame's pose is the state's wrist camera of the same tick.
        c.wait_for("the state of that frame", lambda: wrist.index in _states_by_index(c))
        state = _states_by_index(c)[wrist.index]
        np.testing.assert_allclose(_T(wrist), T_from_list(state["T_base_cam"]), atol=1e-9)
        assert state["arm"] == "xarm6-sim" and len(state["q_rad"]) == 6
        assert c.judges and c.judges[-1]["status"] in ("running", "reached", "collision")
    finally:
        c.close()


def test_a_twist_moves_the_wrist_camera_as_commanded(lockstep_agent):
    c = ArmClient(18000)
    try:
        c.reset("red_cube", 1)
        v = np.array([0.04, -0.03, 0.05])  # cam frame, m/s (0.071 m/s: within the limit)
        w = np.array([0.0, 0.1, 0.3])  # rad/s
        n = 30
        t0 = time.monotonic()
        starts = _run_plan(
            c,
            [
                (5, None),
                (n, (v, np.zeros(3), "camera")),
                (n, (np.zeros(3), w, "camera")),
                (5, None),
            ],
        )
        wall_s = time.monotonic() - t0
        frames, states = _wrist_by_index(c), _states_by_index(c)
        a, b, e = starts[1], starts[2], starts[3]
        assert (b - a, e - b) == (n, n)
        # Lockstep: every tick applied the twist sent for the frame before it, none other.
        assert [states[i]["cmd_seq"] for i in range(a + 1, e + 2)] == [
            c.sent_for[i] for i in range(a, e + 1)
        ]
        # Lockstep: exactly the n ticks after each phase's first frame applied its twist.
        for i in range(a + 1, b + 1):
            np.testing.assert_allclose(states[i]["v_cam_applied"], [*v, 0, 0, 0], atol=1e-12)
        for i in range(b + 1, e + 1):
            np.testing.assert_allclose(states[i]["v_cam_applied"], [0, 0, 0, *w], atol=1e-12)
        assert states[a]["stopped"] and states[e + 1]["stopped"]
        # Translation: n ticks of v along the (unchanged) camera axes.
        Ta, Tb, Te = _T(frames[a]), _T(frames[b]), _T(frames[e])
        moved = Tb[:3, 3] - Ta[:3, 3]
        expected = Ta[:3, :3] @ v * n * DT
        assert np.linalg.norm(moved - expected) < 0.03 * np.linalg.norm(expected), (moved, expected)
        assert np.degrees(np.linalg.norm(matrix_to_rotvec(Ta[:3, :3].T @ Tb[:3, :3]))) < 0.3
        # Rotation about the camera's own origin: it turns in place.
        rotvec = matrix_to_rotvec(Tb[:3, :3].T @ Te[:3, :3])
        np.testing.assert_allclose(
            rotvec, w * n * DT, atol=0.03 * float(np.linalg.norm(w * n * DT))
        )
        assert np.linalg.norm(Te[:3, 3] - Tb[:3, 3]) < 2e-3
        ticks = [states[i]["tick_ms"] for i in range(a, e + 1)]
        print(
            f"\nlockstep, fast client: {2 * n + 10} frames in {wall_s:.2f} s = "
            f"{(2 * n + 10) / wall_s:.1f} fps; tick (apply + render wrist and overhead + "
            f"publish) median {np.median(ticks):.1f} ms, p90 {np.percentile(ticks, 90):.1f} ms"
        )
    finally:
        c.close()


def test_an_unprivileged_agent_renders_nothing_else_and_hides_the_true_pose():
    """``--no-privileged`` (what a learned foresight flies with): frames as a real arm's,
    without the true pose; no render at other poses; the episode queries stay."""
    agent = AgentProcess(["--sim", "--listen", endpoint(18003), "--no-privileged"])
    agent.wait_ready()
    c = ArmClient(18003)
    try:
        c.wait_for("3 frames per camera", lambda: min(c.counts.values()) >= 3)
        for cam in ("wrist", "overhead"):
            f = c.latest(cam)
            assert f.pose_true is None and f.rgb.std() > 5.0
        assert c.latest("wrist").depth_m is not None  # the wrist RGB-D camera's depth
        goal = T_from_list(c.world()["T_base_cam_goal"])
        with pytest.raises(TimeoutError):
            c.query(
                keys.render("xarm", "wrist"),
                encode_pose(pose_from_T(goal, "base", "cam_wrist")),
                timeout_s=2.0,
            )
    finally:
        c.close()
        assert agent.stop() == 0, agent.output()


def test_world_render_and_reset_queryables_answer(lockstep_agent):
    c = ArmClient(18000)
    try:
        world = c.world()
        for key in ("task", "seed", "prompt", "T_base_cam_goal", "T_base_cam_start", "objects"):
            assert key in world
        goal = T_from_list(world["T_base_cam_goal"])
        frame = c.render(goal)
        assert frame.intrinsics.width == 128 and frame.pose_true is not None
        np.testing.assert_allclose(_T(frame), goal, atol=1e-9)
        assert frame.rgb.std() > 5.0
        bad = encode_pose(Pose(np.zeros(3), np.array([1.0, 0, 0, 0]), "ned", "camera"))
        err = c.query_error(keys.render("xarm", "wrist"), bad)
        assert "parent 'base', child 'cam_wrist', got 'ned' -> 'camera'" in err
        # Reset: a new episode; frame indices and stamps keep increasing across it.
        before = c.latest("wrist")
        new = c.reset("red_cube", 5)
        assert new["seed"] == 5 and new["first_frame_index"] > before.index
        assert c.world()["seed"] == 5
        first = c.wrist_after(new["first_frame_index"])
        assert first.stamp_s > before.stamp_s
        np.testing.assert_allclose(_T(first), T_from_list(new["T_base_cam_start"]), atol=1e-4)
        assert not np.allclose(_T(first), _T(before), atol=1e-3)
        for payload, needle in [
            (b"{", "json:"),
            (encode_json({"task": 3}), "reset.task: expected a task name, got 3"),
            (
                encode_json({"task": "red_cube", "seed": -2}),
                "reset.seed: expected an integer >= 0, got -2",
            ),
            (encode_json({"task": "no_such_task", "seed": 0}), "no_such_task"),
        ]:
            assert needle in c.query_error(keys.reset("xarm"), payload)
        assert c.world()["seed"] == 5  # a refused reset changed nothing
    finally:
        c.close()


def test_malformed_payloads_are_rejected_and_logged_and_the_agent_goes_on(lockstep_agent):
    c = ArmClient(18000)
    try:
        c.reset("red_cube", 0)
        c.wait_for("frames", lambda: c.counts["wrist"] >= 3)
        mark = len(lockstep_agent.lines)
        good = encode_twist([0.05, 0, 0], [0, 0, 0], seq=1, stamp_s=0.0)
        nan = struct.pack("<4sBBHQd6d", b"I2ST", 1, 0, 0, 2, 0.0, 0.0, float("nan"), 0, 0, 0, 0)
        bad = [
            (os.urandom(40), "twist: expected exactly 72 bytes, got 40"),
            (b"XXXX" + good[4:], "twist.magic: expected b'I2ST', got b'XXXX'"),
            (nan, "twist.v_m_s[1]: must be finite, got nan"),
            (good + b"\0", "twist: expected exactly 72 bytes, got 73"),
            (good[:71], "twist: expected exactly 72 bytes, got 71"),
        ]
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:  # a second of garbage only: no valid command at all
            for data, _ in bad:
                c.put_twist_bytes(data)
            time.sleep(0.05)
        for _, needle in bad:
            line = lockstep_agent.wait_line(needle, after=mark)
            assert "ERROR" in line and "rejected twist on i2s/xarm/cmd/twist" in line
        c.gripper(encode_json({"closed": "yes"}))
        c.ack(encode_json({"index": -1}))
        lockstep_agent.wait_line("gripper.closed: expected true or false, got 'yes'", after=mark)
        lockstep_agent.wait_line("lockstep ack.index: expected an integer >= 0, got -1", after=mark)
        # Still publishing, never moved on garbage (a rejected twist is no command).
        n = c.counts["wrist"]
        c.wait_for("more frames", lambda: c.counts["wrist"] >= n + 5)
        recent = list(c.states)[-5:]
        assert all(s["stopped"] and s["safety"] == ["no_command"] for s in recent), recent
        assert recent[-1]["rejected"]["twist"] >= 20 and recent[-1]["rejected"]["gripper"] >= 1
        # A valid gripper command still works.
        c.gripper(encode_json({"closed": True}))
        c.wait_for("gripper closed", lambda: bool(c.states) and c.states[-1]["gripper_closed"])
    finally:
        c.close()


def test_limits_are_never_exceeded_and_the_workspace_box_holds(lockstep_agent):
    c = ArmClient(18000)
    try:
        c.reset("red_cube", 2)
        fast = (np.array([0.6, -0.4, 0.3]), np.array([1.0, 0.5, -1.5]), "camera")
        down = (np.array([0.05, 0.0, -0.3]), np.zeros(3), "base")  # into the floor, fast
        starts = _run_plan(c, [(3, None), (20, fast), (60, down), (3, None)])
        frames, states = _wrist_by_index(c), _states_by_index(c)
        idx = [i for i in range(starts[0], starts[3] + 1) if i in frames and i in states]
        assert len(idx) > 80
        for i, j in zip(idx, idx[1:], strict=False):
            applied = np.array(states[j]["v_cam_applied"])
            assert np.linalg.norm(applied[:3]) <= V_MAX + 1e-9
            assert np.linalg.norm(applied[3:]) <= W_MAX + 1e-9
            if j != i + 1:
                continue
            Ti, Tj = _T(frames[i]), _T(frames[j])  # what the camera really did
            assert np.linalg.norm(Tj[:3, 3] - Ti[:3, 3]) / DT <= V_MAX * 1.05
            assert np.linalg.norm(matrix_to_rotvec(Ti[:3, :3].T @ Tj[:3, :3])) / DT <= W_MAX * 1.05
        reasons = {r for i in idx for r in states[i]["safety"]}
        assert {"linear_limit", "angular_limit", "workspace_z_min"} <= reasons, reasons
        z = np.array([_T(frames[i])[2, 3] for i in idx])
        assert z.min() >= Z_MIN - 1e-3, z.min()
        at_floor = [i for i in idx if "workspace_z_min" in states[i]["safety"]]
        # Held at the floor, yet still sliding along it (only the outward part stopped).
        x_first, x_last = _T(frames[at_floor[0]])[0, 3], _T(frames[at_floor[-1]])[0, 3]
        assert abs(z[-1] - Z_MIN) < 2e-3 and x_last - x_first > 0.01
    finally:
        c.close()


@pytest.mark.parametrize("how", ["session_closed", "client_silent"])
def test_lost_link_stops_the_arm_within_the_timeout(realtime_agent, how):
    observer = ArmClient(18001)
    commander = ArmClient(18001)
    try:
        observer.reset("red_cube", 3)
        mark = len(realtime_agent.lines)
        last_sent = 0.0
        t_end = time.monotonic() + 1.0
        while time.monotonic() < t_end:
            commander.send_twist([0.0, 0.03, 0.0], [0.0, 0.0, 0.1])
            last_sent = time.monotonic()
            time.sleep(1.0 / 30.0)
        if how == "session_closed":
            commander.close()
        observer.wait_for("a stopped state", lambda: observer.states[-1]["stopped"], 3.0)
        states = [s for s in list(observer.states) if s["command_wall_s"] > last_sent - 1.0]
        moving = [s for s in states if not s["stopped"]]
        first_stop = next(s for s in states if s["stopped"] and s["command_wall_s"] > last_sent)
        assert moving and first_stop["safety"] == ["timeout"]
        stop_after_s = first_stop["command_wall_s"] - last_sent
        last_move_s = moving[-1]["command_wall_s"] - last_sent
        print(f"\n{how}: stopped {stop_after_s * 1000:.0f} ms after the last twist was sent "
              f"(last moving tick at {last_move_s * 1000:.0f} ms)")  # fmt: skip
        # The last tick that moved ended within the timeout (the guarantee); the stop is
        # decided at the next tick, which a loaded machine may run a little late.
        assert last_move_s + DT <= 0.3 + 0.02
        assert stop_after_s <= 0.3 + DT + 0.1
        # The camera really stands still from then on.
        observer.wrist_after(first_stop["frame_index"] + 4)
        c_frames = [f for _, f in list(observer.frames["wrist"])]
        after = [f for f in c_frames if f.index >= first_stop["frame_index"]]
        np.testing.assert_allclose(_T(after[0]), _T(after[-1]), atol=1e-9)
        line = realtime_agent.wait_line("arm stopped: timeout", after=mark)
        assert "WARNING" in line
    finally:
        observer.close()
        if how != "session_closed":
            commander.close()


def test_the_agent_stops_when_its_parent_is_gone():
    parent = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
    agent = AgentProcess(["--sim", "--listen", endpoint(18002), "--parent-pid", str(parent.pid)])
    try:
        agent.wait_ready()
        parent.kill()
        parent.wait(5)
        t0 = time.monotonic()
        agent.proc.wait(10)
        assert time.monotonic() - t0 < 3.0
        assert agent.proc.returncode == 0
        agent.wait_line(f"parent process {parent.pid} is gone")
    finally:
        parent.kill()
        agent.stop()


def test_cli_refuses_bad_options_clearly():
    from i2s_flight.app.cli import app

    def run(*args: str):
        return CliRunner().invoke(app, ["agent", "xarm", *args])

    for args, needle in [
        ((), "exactly one of --sim"),
        (("--sim", "--ip", "127.0.0.1"), "exactly one of --sim"),
        (("--sim", "--workspace", "1,2,3"), "--workspace: expected xmin,ymin,zmin,xmax,ymax,zmax"),
        (("--sim", "--workspace", "0,0,0,1,1,-1"), "z min 0.0 must be below max -1.0"),
        (("--sim", "--max-linear", "-1"), "AgentLimits.max_linear_m_s"),
        (("--ip", "127.0.0.1", "--clock", "lockstep"), "a real arm runs in realtime"),
    ]:
        result = run(*args)
        text = " ".join(result.output.replace("│", " ").split())  # unwrap rich's error box
        assert result.exit_code == 2 and needle in text, (args, result.output)
