"""A vehicle taken over mid-skill is left alone: a ground station (a pilot) switches the
autopilot out of the offboard mode while the app commands it, and the app stops sending
setpoints at once, aborts the mission with the mode it saw, and neither lands nor switches
modes afterwards.

The real shim (``Simulator`` in this process, strict, plain world, no camera) on MAVLink
instances 165-166, the pymavlink backend on the API port and a pymavlink ground station on
the GCS port, both real UDP.
"""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import numpy as np
import pytest

from i2s_flight.app.flightlog import FlightLog, read_log
from i2s_flight.app.runtime import Aborted, FlightRuntime, RuntimeConfig, TakenOver
from i2s_flight.autopilot import open_autopilot
from i2s_flight.safety import SafetyLimits
from i2s_flight.types import BodyVelocityCommand
from sitl.sim import SimConfig, Simulator
from tests.sitl._mav_client import MavClient

# The ground station's mode switch (QGroundControl's "Hold"): PX4 AUTO.LOITER (main mode 4,
# sub mode 3), ArduCopter LOITER (5).
CASES = [("px4", 165, (4.0, 3.0), "HOLD"), ("ardupilot", 166, (5.0,), "LOITER")]


@pytest.mark.timeout(120)
@pytest.mark.parametrize(("dialect", "instance", "mode_params", "mode"), CASES)
async def test_a_pilots_mode_switch_ends_the_mission_and_the_app_lets_go(
    dialect: str, instance: int, mode_params: tuple[float, ...], mode: str, tmp_path: Path
) -> None:
    sim = Simulator(
        SimConfig(
            world="plain",
            seed=3,
            autopilot=dialect,
            instance=instance,
            camera=None,
            zenoh_endpoint=None,
            speed=2.0,
            prearm_s=0.5,
        )  # fmt: skip
    )
    log = FlightLog(tmp_path / "flight.jsonl", clock=time.monotonic, fsync_every=0)
    marks: dict[str, float] = {}
    with sim:
        ap = open_autopilot("mavlink", sim.ports.api_url)
        gcs = MavClient(sim.ports.gcs_remote)
        try:
            await ap.connect(timeout_s=10.0)
            await asyncio.to_thread(gcs.heartbeat)  # the ground station hears the vehicle
            await ap.wait_ready(timeout_s=30.0)
            await ap.arm(timeout_s=15.0)
            await ap.takeoff(2.0, timeout_s=30.0)
            rt = FlightRuntime(ap, None, SafetyLimits(max_speed_xy_m_s=0.5), log, RuntimeConfig())

            async def mission(rt: FlightRuntime) -> None:
                await rt.enter_offboard()
                end = time.monotonic() + 30.0
                while time.monotonic() < end:  # a skill flying forward, checking for aborts
                    rt.check()
                    rt.command(
                        BodyVelocityCommand(np.array([0.3, 0.0, 0.0]), 0.0, rt.now(), "test")
                    )
                    if "switch" not in marks and time.monotonic() > end - 28.0:
                        marks["switch"] = time.monotonic()
                        # a pilot's switch on the ground station's link, from another thread
                        result = await asyncio.to_thread(
                            gcs.command, gcs.m.MAV_CMD_DO_SET_MODE, 1.0, *mode_params
                        )
                        assert result == gcs.m.MAV_RESULT_ACCEPTED
                    await asyncio.sleep(0.05)

            with pytest.raises((Aborted, TakenOver)):
                await rt.run(mission)
            marks["aborted"] = time.monotonic()
            ended = await rt.safe_end()
            await asyncio.sleep(1.5)  # nothing more may reach the vehicle from the app
            t = ap.telemetry()
        finally:
            log.close()
            gcs.close()
            await ap.close()
    assert sim.error is None
    # 1. Aborted with the mode seen, soon after the switch (HEARTBEATs at 1 Hz).
    assert rt.taken_over == mode and [f.kind for f in rt.faults] == ["taken_over"]
    assert marks["aborted"] - marks["switch"] < 3.0, marks
    assert "left to the autopilot" in ended
    # 2. The app let go: the vehicle stays in the pilot's mode, in the air, not landing.
    assert t.mode == mode and t.in_air and t.armed, t.summary()
    reasons = [m.reason for m in sim.commander.mode_log]
    assert not any("land" in r.lower() for r in reasons[-2:]), reasons
    # 3. No setpoint logged after the fault (the stream sends only while engaged).
    records = read_log(tmp_path / "flight.jsonl")
    fault_t = next(r["t_s"] for r in records if r["kind"] == "fault")
    late = [r for r in records if r["kind"] == "setpoint" and r["t_s"] > fault_t + 0.06]
    assert not late, late[:2]
