"""FlightRuntime against a real lockstep SITL camera: how fast a skill's acknowledgements
let the simulator run. MAVLink instances 160-162, Zenoh TCP 17830-17832.

A skill that reads every frame and acknowledges it at once (``frame_done``) lets a lockstep
simulator run as fast as it renders. On a ``LockstepClock`` (the autopilot's) the runtime
holds each acknowledgement until the wall clock has caught up, so the autopilot's sim-time
timers see the wall-clock setpoint stream at its real rate (what the soak needs).
"""

from __future__ import annotations

import asyncio
from types import SimpleNamespace
from typing import Any

import pytest

from i2s_flight.app.runtime import FlightRuntime
from i2s_flight.camera import CAMERAS
from i2s_flight.camera.base import CameraTimeout
from i2s_flight.frame_clock import LockstepClock, WallClock
from i2s_flight.safety import SafetyLimits
from sitl.camera import CameraSpec
from sitl.sim import SimConfig, Simulator
from soak.wrappers import DropoutCamera, FaultSwitch

VEHICLE = "uav6"


def _sim(instance: int, port: int) -> Simulator:
    return Simulator(
        SimConfig(
            world="plain",
            instance=instance,
            vehicle_name=VEHICLE,
            lockstep=True,
            lockstep_timeout_s=2.0,
            zenoh_endpoint=f"tcp/127.0.0.1:{port}",
            camera=CameraSpec(name="front", width=32, height=32, rate_hz=20.0),
        )
    )


def _camera(port: int) -> Any:
    """The lockstep SITL's front camera over Zenoh."""
    return CAMERAS.create(
        "zenoh", vehicle=VEHICLE, camera="front", endpoint=f"tcp/127.0.0.1:{port}", lockstep=True
    )


async def _sim_speed(instance: int, port: int, real_time: bool, wrap: bool) -> float:
    """Sim seconds per wall second over 30 frames a skill reads and acknowledges at once."""
    sim = _sim(instance, port)
    sim.start()
    try:
        cam = _camera(port)
        camera = DropoutCamera(cam, FaultSwitch()) if wrap else cam
        autopilot = SimpleNamespace(
            telemetry=lambda: SimpleNamespace(stamp_s=0.0),
            clock=LockstepClock() if real_time else WallClock(),  # paced, or not
        )
        rt = FlightRuntime(autopilot, camera, SafetyLimits())  # type: ignore[arg-type]
        loop = asyncio.get_running_loop()
        stamps, walls = [], []
        async with camera:
            with rt.consume_frames():
                async for frame in camera.frames(timeout_s=5.0):
                    stamps.append(frame.stamp_s)
                    walls.append(loop.time())
                    rt.frame_done(frame)
                    if len(stamps) == 40:
                        break
    finally:
        sim.stop()
    assert sim.error is None
    # The last 30 frames: the simulator has seen the acks and steps on each one.
    return (stamps[-1] - stamps[-30]) / (walls[-1] - walls[-30])


@pytest.mark.timeout(60)
async def test_a_skills_acknowledgements_run_free_by_default() -> None:
    speed = await _sim_speed(160, 17830, real_time=False, wrap=False)
    print(f"free lockstep: {speed:.1f}x")
    assert speed > 1.5


@pytest.mark.timeout(60)
async def test_a_paced_lockstep_clock_holds_the_sim_to_the_wall_via_the_soak_camera() -> None:
    # Through the soak's drop-out wrapper, which once hid the camera's lockstep flag.
    speed = await _sim_speed(161, 17831, real_time=True, wrap=True)
    print(f"paced lockstep: {speed:.2f}x")
    assert 0.8 < speed < 1.15


@pytest.mark.timeout(60)
async def test_a_camera_drop_out_keeps_the_lockstep_sim_at_real_time() -> None:
    """While the soak's camera drops frames it acknowledges them itself; at once, the sim
    ran 7x the wall clock, so the app's 1 s (wall) stale limit let the last setpoint fly
    7 simulated seconds into the door frame."""
    sim = _sim(162, 17832)
    sim.start()
    try:
        switch = FaultSwitch()
        camera = DropoutCamera(_camera(17832), switch)
        loop = asyncio.get_running_loop()
        async with camera:
            before = await camera.latest(timeout_s=5.0)
            camera.done(before)
            switch.set(True)
            t0 = loop.time()
            with pytest.raises(CameraTimeout):
                await camera.latest(timeout_s=1.5)
            switch.set(False)
            after = await camera.latest(timeout_s=5.0)
            wall_s = loop.time() - t0
    finally:
        sim.stop()
    assert sim.error is None
    assert switch.hits > 5, "frames were dropped"
    speed = (after.stamp_s - before.stamp_s) / wall_s
    print(f"sim speed during the drop-out: {speed:.2f}x")
    assert speed < 1.3
