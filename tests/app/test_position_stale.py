"""Stale state is a fault: a position that freezes while HEARTBEATs go on makes the app hold.

The real shim (``Simulator`` in this process at 3x real time, plain world, no camera) and
the pymavlink backend over UDP; the shim's test switch
``MavlinkEndpoint.freeze_local_position`` stops LOCAL_POSITION_NED and nothing else.
MAVLink instance 162.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from i2s_flight.app.flightlog import FlightLog, read_log
from i2s_flight.app.runtime import FlightRuntime, RuntimeConfig
from i2s_flight.autopilot import Telemetry, open_autopilot
from i2s_flight.frame_clock import DeterministicClock, FrameClock, TickClock, WallClock
from i2s_flight.safety import SafetyLimits, govern
from i2s_flight.types import BodyVelocityCommand, Frame, Intrinsics
from sitl.sim import Simulator
from tests.app._flight import api_url, is_zero, running_sim

INSTANCE = 162
LIMITS = SafetyLimits(max_speed_xy_m_s=0.5)
FORWARD_M_S = 0.3
FREEZE_S = 1.5  # "frozen for 1 s while heartbeats continue" (issue 17), with room to spare
HOLD_WITHIN_S = 1.0  # from the freeze: every setpoint after this is a hold


@pytest.fixture(scope="module")
def sim() -> Iterator[Simulator]:
    with running_sim(INSTANCE, world="plain", speed=3.0) as s:
        yield s


@pytest.mark.timeout(90)
async def test_a_frozen_position_holds_with_heartbeats_alive_and_flight_resumes(
    sim: Simulator, tmp_path: Path
) -> None:
    ap = open_autopilot("mavlink", api_url(INSTANCE))
    await ap.connect(timeout_s=10.0)
    await ap.wait_ready(timeout_s=10.0)
    await ap.arm()
    await ap.takeoff(1.5, timeout_s=20.0)
    log = FlightLog(tmp_path / "flight.jsonl", clock=time.monotonic, fsync_every=0)
    cfg = RuntimeConfig()
    assert cfg.position_max_age_s == 0.5  # the default
    rt = FlightRuntime(ap, None, LIMITS, log, cfg)
    marks: dict[str, Any] = {"heartbeat_age_s": [], "true_speed_m_s": []}

    async def forward(duration_s: float, sample: bool = False) -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            cmd = BodyVelocityCommand(np.array([FORWARD_M_S, 0.0, 0.0]), 0.0, rt.now(), "test")
            rt.command(cmd)
            if sample:
                marks["heartbeat_age_s"].append(ap.telemetry().heartbeat_age_s)
                marks["true_speed_m_s"].append(float(np.linalg.norm(sim.vehicle.state.v_ned_m_s)))
            await asyncio.sleep(0.05)

    async def main(rt: FlightRuntime) -> None:
        await rt.enter_offboard()
        await forward(1.5)  # flying forward
        marks["speed_before"] = float(np.linalg.norm(sim.vehicle.state.v_ned_m_s))
        frozen0 = sim.endpoint.stats["local_position_frozen"]
        marks["freeze"] = time.monotonic()
        sim.endpoint.freeze_local_position = True
        try:
            await forward(FREEZE_S, sample=True)
        finally:
            sim.endpoint.freeze_local_position = False
        marks["unfreeze"] = time.monotonic()
        marks["frozen_messages"] = sim.endpoint.stats["local_position_frozen"] - frozen0
        await forward(1.5)  # fresh positions again: the same request flies again
        marks["speed_after"] = float(np.linalg.norm(sim.vehicle.state.v_ned_m_s))
        marks["end"] = time.monotonic()
        rt.hold()
        await rt.sleep(1.0)
        await rt.leave_offboard()

    try:
        await rt.run(main)
        await ap.land(wait=True)
    finally:
        log.close()
        await ap.close()

    freeze, unfreeze, end = marks["freeze"], marks["unfreeze"], marks["end"]
    records = read_log(tmp_path / "flight.jsonl")
    setpoints = [r for r in records if r["kind"] == "setpoint"]
    stale = [r for r in setpoints if "stale" in r["reasons"]]
    # 0. The freeze was a freeze of the position only: the shim held back positions while
    #    HEARTBEATs kept the link alive throughout, and the vehicle was flying.
    assert marks["frozen_messages"] > 10
    assert max(marks["heartbeat_age_s"]) < cfg.heartbeat_lost_s
    assert not rt.link_lost
    assert marks["speed_before"] > 0.2
    # 1. No hold before the position's age reached its limit, one soon after.
    assert stale, "no setpoint was held for the stale position"
    first_s = stale[0]["t_s"] - freeze
    print(f"first stale hold {first_s:.3f} s after the freeze (limit {cfg.position_max_age_s} s)")
    assert cfg.position_max_age_s - 0.1 <= first_s <= HOLD_WITHIN_S, first_s
    assert all(r["t_s"] >= freeze for r in stale)
    # 2. From then to the thaw every setpoint sent is a hold, with the reason, while the
    #    request still asked to fly; and the vehicle did stop.
    held = [r for r in setpoints if freeze + HOLD_WITHIN_S <= r["t_s"] <= unfreeze]
    assert len(held) >= 0.8 * 20 * (FREEZE_S - HOLD_WITHIN_S), len(held)
    assert all(is_zero(r["sent"]) and "stale" in r["reasons"] for r in held), held[:3]
    assert all(r["source"] == "test" and not is_zero(r["requested"]) for r in held)
    assert marks["true_speed_m_s"][-1] < 0.1, marks["true_speed_m_s"][-5:]
    # 3. The fault was recorded once, and its end.
    faults = [r["message"] for r in records if r["kind"] == "fault"]
    assert len([m for m in faults if m.startswith("position_stale")]) == 1, faults
    assert [f.kind for f in rt.faults].count("position_stale") == 1
    events = [r for r in records if r["kind"] == "event" and r["message"] == "position back"]
    assert len(events) == 1 and freeze < events[0]["t_s"] < unfreeze + 0.3
    # 4. Fresh positions: flight resumes (the governor's slew ramps the request back up).
    resumed = [r for r in setpoints if unfreeze + 0.4 <= r["t_s"] <= end]
    assert len(resumed) >= 20
    assert all(
        "stale" not in r["reasons"] and r["sent"]["v_level_frd_m_s"][0] > 0.1 for r in resumed
    )
    assert marks["speed_after"] > 0.2


# --- the judgement itself: which clock, which limit -------------------------------------


class _Vehicle:
    """An autopilot that only reports a Telemetry (the real type); a lockstep camera."""

    lockstep = True

    def __init__(self, clock: TickClock | None = None) -> None:
        self.clock = clock or WallClock()  # Autopilot.clock: the flight's
        self.t = Telemetry()

    def telemetry(self) -> Telemetry:
        return self.t

    def set(self, *, wall_age_s: float, position_stamp_s: float = 10.0) -> None:
        self.t = Telemetry(
            stamp_s=position_stamp_s,
            p_ned_m=np.array([1.0, 2.0, -1.5]),
            v_ned_m_s=np.zeros(3),
            q_ned_frd=np.array([1.0, 0.0, 0.0, 0.0]),
            yaw_rad=0.0,
            in_air=True,
            heartbeat_age_s=0.1,  # the link is alive throughout
            position_age_s=wall_age_s,
            position_stamp_s=position_stamp_s,
        )


def _frame_at(stamp_s: float) -> Frame:
    K = Intrinsics.from_fov(8, 8, 60.0)
    return Frame(rgb=np.zeros((8, 8, 3), np.uint8), stamp_s=stamp_s, intrinsics=K, index=3)


MOVING = BodyVelocityCommand(np.array([0.4, 0.0, 0.0]), 0.0)


def is_zero_command(cmd: BodyVelocityCommand) -> bool:
    return not np.any(cmd.v_level_frd_m_s) and cmd.yaw_rate_rad_s == 0.0


def test_on_the_wall_an_old_position_makes_the_governor_hold_despite_heartbeats() -> None:
    v = _Vehicle()
    rt = FlightRuntime(v, None, LIMITS)  # type: ignore[arg-type]
    v.set(wall_age_s=0.05)
    assert rt.snapshot() is not None
    assert govern(MOVING, None, 0.05, rt.snapshot(), LIMITS).reasons == ()
    v.set(wall_age_s=0.6)
    assert rt._position_stale(v.t) == (True, "no position for 0.60 s (limit 0.5 s)")
    assert rt.snapshot() is None
    res = govern(MOVING, None, 0.05, rt.snapshot(), LIMITS)
    assert res.reasons == ("stale",) and is_zero_command(res.command)
    v.set(wall_age_s=float("inf"))  # never had one
    assert rt.snapshot() is None
    with pytest.raises(ValueError, match="RuntimeConfig.position_max_age_s"):
        RuntimeConfig(position_max_age_s=0.0)


@pytest.mark.parametrize("frame_clock", [False, True], ids=["sim-camera-clock", "frame-clock"])
def test_in_lockstep_the_position_ages_in_sim_time_with_a_wall_backstop(frame_clock: bool) -> None:
    v = _Vehicle(DeterministicClock(FrameClock(stall_s=10.0)) if frame_clock else None)
    cfg = (
        RuntimeConfig(camera_stale_backstop_s=10.0)
        if frame_clock
        else RuntimeConfig(camera_stale_clock="sim", camera_stale_backstop_s=10.0)
    )
    rt = FlightRuntime(v, v, LIMITS, config=cfg)  # type: ignore[arg-type]
    assert rt.frame_clocked == frame_clock
    rt._frame = _frame_at(10.1)
    # The simulator waited 3 s of wall time for the app: the position is old on the wall
    # but only 0.1 s old in sim time, and the vehicle stood still with it.
    v.set(wall_age_s=3.0, position_stamp_s=10.0)
    assert rt._position_stale(v.t)[0] is False and rt.snapshot() is not None
    # Frames went on (sim time moved) while positions stopped: stale in sim time.
    rt._frame = _frame_at(10.7)
    stale, why = rt._position_stale(v.t)
    assert stale and "0.70 s of sim time" in why and rt.snapshot() is None
    # The simulator froze altogether: the wall backstop.
    rt._frame = _frame_at(10.1)
    v.set(wall_age_s=10.5, position_stamp_s=10.0)
    stale, why = rt._position_stale(v.t)
    assert stale and "backstop" in why
