"""The whole shim loop: scripted flights judged through the door and into the wall, the
camera tilting with the body, lockstep, the published clock and the CLI's clean stop."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from i2s_flight.frames import quat_to_matrix
from i2s_flight.link import keys
from i2s_flight.link.codec import decode_frame
from i2s_flight.link.config import ZenohSettings, open_session
from sitl.camera import CameraSpec
from sitl.commander import CommandResult, NavMode
from sitl.judge import Outcome
from sitl.sim import SimConfig, Simulator
from sitl.vehicle import ControlTarget

# MAVLink instances 180-199, Zenoh ports 17900-17999 belong to this file.


def _sim(**kw: object) -> Simulator:
    kw.setdefault("zenoh_endpoint", None)
    kw.setdefault("camera", None)
    kw.setdefault("ideal", True)  # scripted flights arm at t = 0
    return Simulator(SimConfig(**kw))  # type: ignore[arg-type]


def _run_until(sim: Simulator, cond, max_s: float) -> None:  # type: ignore[no-untyped-def]
    end = sim.t_s + max_s
    while sim.t_s < end and not cond():
        sim.step()
    assert cond(), f"condition not met within {max_s} s of sim time"


def _takeoff(sim: Simulator, alt_m: float) -> None:
    c = sim.commander
    sim.params.set("MIS_TAKEOFF_ALT", alt_m)  # PX4 climbs to MIS_TAKEOFF_ALT
    assert c.arm(sim.t_s, sim.vehicle.state) == CommandResult.ACCEPTED
    assert c.takeoff(sim.t_s, sim.vehicle.state) == CommandResult.ACCEPTED
    _run_until(
        sim,
        lambda: c.mode is NavMode.HOLD and abs(-sim.vehicle.state.p_ned_m[2] - alt_m) < 0.1,
        20.0,
    )


def _fly_velocity(sim: Simulator, v_ned: np.ndarray, duration_s: float, stop=lambda: False) -> None:  # type: ignore[no-untyped-def]
    """Offboard as a companion computer does it: a live stream first, then the mode."""
    c = sim.commander
    z_hold = float(sim.vehicle.state.p_ned_m[2])
    for i in range(int(duration_s / sim.vehicle.dt_s)):
        if i % 10 == 0:  # 25 Hz setpoints; vz holds the altitude
            v = np.array([v_ned[0], v_ned[1], 1.0 * (z_hold - sim.vehicle.state.p_ned_m[2])])
            c.offboard_setpoint(sim.t_s, ControlTarget.velocity(v, yaw_rate_rad_s=0.0))
        if i == 20:
            assert (
                c.set_mode(sim.t_s, NavMode.OFFBOARD, sim.vehicle.state) == CommandResult.ACCEPTED
            )
        sim.step()
        if stop():
            return


def test_scripted_flight_through_the_middle_of_the_door_is_crossed() -> None:
    sim = _sim(world="door-easy", seed=3, instance=180)
    try:
        door = sim.world.door
        assert door is not None
        _takeoff(sim, alt_m=float(-door.center_ned_m[2]))
        # Line up with the opening, then fly north through it.
        lateral = float(door.center_ned_m[1] - sim.vehicle.state.p_ned_m[1])
        _fly_velocity(sim, np.array([0.0, np.sign(lateral) * 0.5, 0.0]), abs(lateral) / 0.5 + 0.1)
        _fly_velocity(
            sim, np.array([0.8, 0.0, 0.0]), 12.0, stop=lambda: sim.judge.result is not None
        )
        assert sim.outcome is Outcome.CROSSED, sim.judge.result
        assert not sim.vehicle.state.crashed
    finally:
        sim.close()


def test_scripted_flight_into_the_wall_is_a_collision_and_crashes() -> None:
    sim = _sim(world="door-easy", seed=3, instance=181)
    try:
        door = sim.world.door
        assert door is not None
        _takeoff(sim, alt_m=1.0)
        # 1 m beside the opening: straight into the wall.
        _fly_velocity(sim, np.array([0.0, 0.5, 0.0]), (door.width_m / 2 + 0.6) / 0.5)
        _fly_velocity(
            sim, np.array([0.8, 0.0, 0.0]), 12.0, stop=lambda: sim.judge.result is not None
        )
        result = sim.judge.result
        assert result is not None and result.outcome is Outcome.COLLISION
        assert "wall" in result.detail or "door_frame" in result.detail, result.detail
        _run_until(sim, lambda: sim.vehicle.state.on_ground, 10.0)
        assert sim.vehicle.state.crashed and not sim.commander.armed
    finally:
        sim.close()


def _camera_elevation_deg(sim: Simulator) -> float:
    pose = sim.last_frame.pose_true
    assert pose is not None
    z_cam_ned = quat_to_matrix(pose.q_wxyz)[:, 2]
    return float(np.degrees(np.arcsin(-z_cam_ned[2])))


def test_the_image_tilts_while_accelerating() -> None:
    sim = _sim(world="door-easy", seed=1, instance=182, camera=CameraSpec(width=64, height=64))
    try:
        _takeoff(sim, alt_m=1.2)
        level = _camera_elevation_deg(sim)
        img_level = sim.last_frame.rgb.astype(float)
        assert abs(level) < 1.0
        pitches = []
        c = sim.commander
        for i in range(int(1.0 / sim.vehicle.dt_s)):
            if i % 10 == 0:
                c.offboard_setpoint(
                    sim.t_s, ControlTarget.velocity(np.array([2.0, 0.0, 0.0]), yaw_rate_rad_s=0.0)
                )
            if i == 20:
                c.set_mode(sim.t_s, NavMode.OFFBOARD, sim.vehicle.state)
            sim.step()
            if sim.ticks % 8 == 0:
                pitches.append(_camera_elevation_deg(sim))
        # Nose down to accelerate forward: the camera looks down and the image moves.
        assert min(pitches) < -3.0, pitches
        assert np.abs(sim.last_frame.rgb.astype(float) - img_level).mean() > 2.0
    finally:
        sim.close()


def test_frames_and_clock_over_zenoh_and_lockstep_waits_for_acks() -> None:
    endpoint = "tcp/127.0.0.1:17901"
    sim = _sim(
        world="plain",
        seed=0,
        instance=183,
        camera=CameraSpec(width=64, height=64),
        zenoh_endpoint=endpoint,
        lockstep=True,
        lockstep_timeout_s=0.3,
    )
    client = open_session(ZenohSettings(mode="client", connect=(endpoint,)))
    frames: list = []
    clock: list[float] = []
    ack = client.declare_publisher(keys.lockstep_ack("uav0"))
    acking = threading.Event()
    acking.set()

    def on_frame(sample) -> None:  # type: ignore[no-untyped-def]
        f = decode_frame(sample.payload.to_bytes())
        frames.append(f)
        if acking.is_set():
            ack.put(str(f.index).encode())

    subs = [
        client.declare_subscriber(keys.camera("uav0", "front"), on_frame),
        client.declare_subscriber(
            keys.clock("uav0"), lambda s: clock.append(json.loads(s.payload.to_bytes())["t_s"])
        ),
    ]
    try:
        time.sleep(0.5)
        deadline = time.monotonic() + 10
        while not sim.gate.attached and time.monotonic() < deadline:
            sim.step()
        assert sim.gate.attached
        t0_wall, t0_sim = time.monotonic(), sim.t_s
        sim.run(duration_s=3.0)
        rtf_acked = 3.0 / (time.monotonic() - t0_wall)
        assert rtf_acked > 1.0  # faster than real time with a prompt controller
        # Frames carry K, increasing indices and sim-time stamps one camera period apart.
        assert frames[-1].intrinsics == sim.renderer.spec.intrinsics  # type: ignore[union-attr]
        stamps = np.array([f.stamp_s for f in frames[-60:]])
        assert np.allclose(np.diff(stamps), 1 / 30, atol=0.005)
        assert [f.index for f in frames[-10:]] == list(
            range(frames[-10].index, frames[-10].index + 10)
        )
        assert clock and clock[-1] <= sim.t_s + 1e-9 and clock[-1] > t0_sim
        # A controller that stops answering: the sim waits (bounded), never deadlocks.
        acking.clear()
        t1 = time.monotonic()
        sim.run(duration_s=0.2)
        assert sim.gate.timeouts >= 1
        assert time.monotonic() - t1 < 5.0
    finally:
        for s in subs:
            s.undeclare()
        client.close()
        sim.close()


def test_sitl_cli_heartbeats_and_stops_cleanly_on_ctrl_c() -> None:
    from pymavlink import mavutil

    instance = 184
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sitl",
            "--world",
            "plain",
            "--instance",
            str(instance),
            "--zenoh",
            "none",
            "--no-camera",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{14540 + instance}", source_system=245)
        hb = conn.recv_match(type="HEARTBEAT", blocking=True, timeout=20)
        assert hb is not None and hb.autopilot == 12 and hb.type == 2
        conn.close()
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=15)
        assert proc.returncode == 0, out
        assert "stopped cleanly" in out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.mark.parametrize("bad", [["--world", "moon"], ["--speed", "0"], ["--camera-size", "big"]])
def test_sitl_cli_rejects_bad_arguments(bad: list[str]) -> None:
    r = subprocess.run(
        [sys.executable, "-m", "sitl", "--zenoh", "none", *bad],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2, r.stdout + r.stderr
    assert (
        ("moon" in r.stderr + r.stdout)
        or ("speed" in r.stderr + r.stdout)
        or ("camera-size" in r.stderr + r.stdout)
    )
