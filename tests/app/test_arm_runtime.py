"""The arm runtime against a real simulated agent (PyBullet xArm6, real Zenoh on loopback):
every twist it publishes is the governor's output and within the limits as the agent
receives it; a stale wrist camera or state gives zero twists, then a fault; no state at
all is a lost link; lockstep frames are acknowledged one by one; the gripper and an abort.

Zenoh TCP 18080-18089 (see tests/app/_arm.py).
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from i2s_flight.app.arm_runtime import ArmRuntime, ArmRuntimeConfig
from i2s_flight.app.flightlog import FlightLog, read_log
from i2s_flight.app.fly_arm import _wait_state as wait_state
from i2s_flight.app.runtime import Aborted, LinkLost
from i2s_flight.camera.base import CAMERAS, CameraTimeout
from i2s_flight.robot.arm_link import ArmLink
from i2s_flight.safety import TwistLimits, govern_twist
from i2s_flight.types import Twist
from tests.app._arm import AGENT, RELAY, core_session, core_with_relay, running_agent

LIM = TwistLimits(
    max_speed_m_s=0.05, max_rate_rad_s=0.3, max_accel_m_s2=0.5, max_ang_accel_rad_s2=2.0
)
TOL = 1e-9
#: Zenoh and the GIL (the agent shares this process) add a little to every deadline.
LAG_S = 0.1


async def _run(
    session: Any,
    robot: str,
    main: Callable[[ArmRuntime], Awaitable[Any]],
    *,
    tmp_path: Path,
    lockstep: bool = False,
    config: ArmRuntimeConfig | None = None,
) -> tuple[ArmRuntime, Path]:
    log_path = tmp_path / f"arm_{time.monotonic_ns()}.jsonl"
    flightlog = FlightLog(log_path, clock=time.monotonic, fsync_every=0)
    link = ArmLink(session, robot, lockstep=lockstep)
    wrist = CAMERAS.create("zenoh", vehicle=robot, camera="wrist", session=session)
    await wrist.start()
    rt = ArmRuntime(link, wrist, LIM, flightlog=flightlog, lockstep=lockstep, config=config)
    try:
        # As the app does (fly_arm waits for the first state before it runs): on a cold
        # machine the agent's first state can take longer than the 3 s link-lost limit.
        await wait_state(link, 20.0)
        await asyncio.wait_for(rt.run(main), 30.0)
    finally:
        await wrist.close()
        link.close()
        flightlog.close()
    return rt, log_path


def _v(t: Any) -> np.ndarray:
    return np.concatenate([t.v_m_s, t.w_rad_s])


async def test_every_published_twist_is_the_governors_output_within_the_limits(
    tmp_path: Path,
) -> None:
    with running_agent(18080), core_with_relay(18080) as (session, relay):
        rng = np.random.default_rng(0)

        async def main(rt: ArmRuntime) -> None:
            await rt.engage()
            end = time.monotonic() + 1.5
            while time.monotonic() < end:  # a wild controller: far over the limits, turning
                v6 = rng.normal(0.0, 0.3, 6)  # every 0.25 s to a new direction
                for _ in range(12):
                    rt.command_twist(Twist.from_vector(v6), "test")
                    await asyncio.sleep(0.02)
            with pytest.raises(ValueError, match="non-finite"):
                rt.command_twist(Twist.from_vector([0, math.nan, 0, 0, 0, 0]), "test")
            rt.hold()
            await asyncio.sleep(0.2)

        rt, log_path = await _run(session, RELAY, main, tmp_path=tmp_path)
        got = sorted((t for _, t in relay.recorded()), key=lambda t: t.seq)
    # 1. What the agent received: every twist, in order, within the limits, slew-limited.
    assert [t.seq for t in got] == list(range(len(got))), "a twist was lost or reordered"
    assert len(got) >= 0.8 * 30 * 1.5, f"only {len(got)} twists in 1.5 s (30 Hz stream)"
    speeds = [np.linalg.norm(t.v_m_s) for t in got]
    assert max(speeds) <= LIM.max_speed_m_s + TOL
    assert max(np.linalg.norm(t.w_rad_s) for t in got) <= LIM.max_rate_rad_s + TOL
    at_limit = [
        np.linalg.norm(t.v_m_s) > LIM.max_speed_m_s - 1e-6
        or np.linalg.norm(t.w_rad_s) > LIM.max_rate_rad_s - 1e-6
        for t in got
    ]
    assert sum(at_limit) > 5, "the speed and rate limits never bit"
    # The slew: against the last twist sent at an earlier stamp (robot time; twists of one
    # stamp replace each other), and a stop is never slew-limited.
    ref = None
    for a, b in zip(got, got[1:], strict=False):
        if b.stamp_s > a.stamp_s:
            ref = a
        if np.any(_v(b)) and ref is not None:
            dt = b.stamp_s - ref.stamp_s
            assert np.linalg.norm(b.v_m_s - ref.v_m_s) <= LIM.max_accel_m_s2 * dt + 1e-7, (ref, b)
            assert np.linalg.norm(b.w_rad_s - ref.w_rad_s) <= LIM.max_ang_accel_rad_s2 * dt + 1e-7
    assert not np.any(_v(got[-1])), "the last word is a stop"
    # 2. Each one is exactly govern_twist of what was asked (the runtime's own log).
    records = [r for r in read_log(log_path, ("setpoint",))]
    assert [r["seq"] for r in records] == [t.seq for t in got]
    last: Twist | None = None
    last_t = prev_t = -math.inf
    prev: Twist | None = None
    for r, t in zip(records, got, strict=True):
        if r["t_s"] > last_t:
            prev, prev_t = last, last_t
        req = Twist(np.array(r["requested"]["v_cam_m_s"]), np.array(r["requested"]["w_cam_rad_s"]))
        dt = float(r["dt_s"]) if r["dt_s"] != "inf" else math.inf
        assert dt == min(r["t_s"] - prev_t, dt), (
            "the slew's dt is at most the time since the reference"
        )
        expect, reasons = govern_twist(req, prev, dt, LIM)
        np.testing.assert_allclose(_v(t), expect.as_vector(), atol=1e-12)
        assert list(reasons) == r["reasons"]
        assert t.stamp_s == r["t_s"]
        last, last_t = expect, r["t_s"]
    assert rt.faults == []


async def test_stale_camera_gives_zero_twists_then_a_fault(tmp_path: Path) -> None:
    cut_at: list[float] = []
    with running_agent(18081), core_with_relay(18081) as (session, relay):

        async def main(rt: ArmRuntime) -> None:
            await rt.engage()
            start = time.monotonic()
            with rt.consume_frames():
                last = -1
                # A skill that keeps commanding as if all were well, even without frames.
                while time.monotonic() - start < 2.5:
                    if time.monotonic() - start > 0.8 and not cut_at:
                        cut_at.append(relay.cut("camera/wrist"))
                    rt.command_twist(Twist(np.array([0.0, 0.0, 0.02]), np.zeros(3)), "servo")
                    try:
                        f = await rt.next_frame(last, timeout_s=0.05)
                        last = f.index
                        rt.frame_done(f)
                    except CameraTimeout:
                        pass
            with pytest.raises(CameraTimeout):
                await rt.next_frame(last)

        rt, log_path = await _run(session, RELAY, main, tmp_path=tmp_path)
        got = relay.recorded()
    t_last_frame = cut_at[0]
    before = [t for w, t in got if w < t_last_frame]
    after = [(w, t) for w, t in got if w > t_last_frame + rt.config.camera_stale_s + LAG_S]
    assert any(np.any(_v(t)) for t in before), "the runtime moved the arm while frames came"
    assert after and all(not np.any(_v(t)) for _, t in after), "a twist left with a stale camera"
    faults = [f for f in rt.faults if f.kind == "camera_stale"]
    assert len(faults) == 1, rt.faults
    fault_wall = next(r for r in read_log(log_path, ("fault",)) if "camera_stale" in r["message"])[
        "t_s"
    ]
    first_zero = min(w for w, t in got if w > t_last_frame and not np.any(_v(t)))
    assert first_zero <= fault_wall + LAG_S, "zero twists come first, the fault with them"
    assert fault_wall <= t_last_frame + rt.config.camera_stale_s + 2 * LAG_S


async def test_stale_state_gives_zero_twists_then_a_fault_and_none_is_a_lost_link(
    tmp_path: Path,
) -> None:
    cut_at: list[float] = []
    config = ArmRuntimeConfig(link_lost_s=1.2)
    with running_agent(18082), core_with_relay(18082) as (session, relay):

        async def main(rt: ArmRuntime) -> None:
            await rt.engage()
            start = time.monotonic()
            while True:  # ends with LinkLost from the watchdog
                if time.monotonic() - start > 0.6 and not cut_at:
                    cut_at.append(relay.cut("state"))
                rt.command_twist(Twist(np.array([0.0, 0.0, 0.02]), np.zeros(3)), "servo")
                await asyncio.sleep(0.02)

        runtimes: list[ArmRuntime] = []

        async def keep(rt: ArmRuntime) -> None:
            runtimes.append(rt)
            await main(rt)

        with pytest.raises(LinkLost, match="no arm state for"):
            await _run(session, RELAY, keep, tmp_path=tmp_path, config=config)
        got = relay.recorded()
    rt = runtimes[0]
    t_cut = cut_at[0]
    kinds = [f.kind for f in rt.faults]
    assert kinds == ["state_stale", "link_lost"], kinds
    assert rt.link_lost
    after = [t for w, t in got if w > t_cut + config.state_stale_s + LAG_S]
    assert after and all(not np.any(_v(t)) for t in after)
    last_sent = max(w for w, _ in got)
    assert last_sent <= t_cut + config.link_lost_s + config.watchdog_period_s + LAG_S, (
        "nothing is sent once the link is lost"
    )


async def test_lockstep_acknowledges_each_wrist_frame_and_never_stalls_the_sim(
    tmp_path: Path,
) -> None:
    rate = 20.0
    with running_agent(18083, clock="lockstep", rate_hz=rate) as agent:
        session = core_session(18083)
        seen: list[tuple[int, float]] = []

        async def main(rt: ArmRuntime) -> None:
            await rt.engage()
            with rt.consume_frames():  # a skill: one frame at a time, each acknowledged
                last = -1
                for _ in range(40):
                    f = await rt.next_frame(last)
                    seen.append((f.index, f.stamp_s))
                    rt.command_twist(Twist(np.array([0.0, 0.0, 0.01]), np.zeros(3)), "servo")
                    await asyncio.sleep(0.005)  # a controller step
                    rt.frame_done(f)
                    last = f.index
            # No skill consuming: the pump acknowledges, the sim runs on by itself.
            n0 = agent.frame_index
            await asyncio.sleep(0.5)
            assert agent.frame_index - n0 >= 5

        try:
            rt, _ = await _run(session, AGENT, main, tmp_path=tmp_path, lockstep=True)
        finally:
            session.close()
        timeouts = agent.gate.timeouts
    indices = [i for i, _ in seen]
    assert indices == list(range(indices[0], indices[0] + len(indices))), "a frame was skipped"
    dts = np.diff([t for _, t in seen])
    np.testing.assert_allclose(dts, 1.0 / rate, atol=1e-9)  # one tick of sim time per frame
    assert timeouts == 0, "the simulator waited out an ack"
    assert rt.faults == []


async def test_gripper_closes_and_an_abort_stops_the_arm(tmp_path: Path) -> None:
    with running_agent(18084), core_with_relay(18084) as (session, relay):
        aborted_at: list[float] = []

        async def forever(rt: ArmRuntime) -> None:
            while True:
                rt.check()
                rt.command_twist(Twist(np.array([0.0, 0.0, 0.02]), np.zeros(3)), "servo")
                await asyncio.sleep(0.02)

        async def main(rt: ArmRuntime) -> None:
            await rt.engage()
            assert await rt.set_gripper(True, timeout_s=2.0)
            state = rt.link.state()
            assert state is not None and state.gripper_closed
            asyncio.get_running_loop().call_later(
                0.5, lambda: (aborted_at.append(time.monotonic()), rt.abort("SIGINT"))
            )
            with pytest.raises(Aborted, match="SIGINT"):
                await rt.abortable(forever(rt))
            assert await rt.safe_end() == "stopped"
            await asyncio.sleep(0.5)  # the stream runs on: with zero twists only

        rt, _ = await _run(session, RELAY, main, tmp_path=tmp_path)
        got = relay.recorded()
    t_abort = aborted_at[0]
    assert any(np.any(_v(t)) for w, t in got if w < t_abort)
    after = [t for w, t in got if w > t_abort + LAG_S]
    assert after and all(not np.any(_v(t)) for t in after)


async def test_in_lockstep_a_stale_camera_is_judged_on_the_sim_clock(tmp_path: Path) -> None:
    """The camera stops while the agent's clock runs on (it ticks on after each 1 s ack
    timeout): the last frame ages in sim time, and the runtime holds and faults on that,
    not on the wall clock (which a starved CPU also stops)."""
    rate = 5.0  # 0.2 s of sim time per tick: 0.5 s are three ticks, about 2-3 s of wall
    cut_at: list[float] = []
    ended_at: list[float] = []
    with (
        running_agent(18085, clock="lockstep", rate_hz=rate),
        core_with_relay(18085) as (session, relay),
    ):

        async def main(rt: ArmRuntime) -> None:
            await rt.engage()
            start = time.monotonic()
            with rt.consume_frames():
                last = -1
                while True:
                    if time.monotonic() - start > 0.5 and not cut_at:
                        cut_at.append(relay.cut("camera/wrist"))
                    try:
                        f = await rt.next_frame(last)
                    except CameraTimeout:
                        ended_at.append(time.monotonic())
                        break
                    rt.command_twist(Twist(np.array([0.0, 0.0, 0.02]), np.zeros(3)), "servo")
                    rt.frame_done(f)
                    last = f.index
            await asyncio.sleep(0.5)

        rt, log_path = await _run(session, RELAY, main, tmp_path=tmp_path, lockstep=True)
        got = relay.recorded()
    (fault,) = [f for f in rt.faults if f.kind == "camera_stale"]
    assert "of sim time" in fault.detail, fault.detail
    t_fault = next(r for r in read_log(log_path, ("fault",)) if "camera_stale" in r["message"])[
        "t_s"
    ]
    assert 1.0 < t_fault - cut_at[0] < 5.0, "judged on the sim clock: three agent ticks"
    assert ended_at[0] - t_fault < LAG_S, "the fault ends the skill's wait (not the 10 s backstop)"
    after = [t for w, t in got if w > t_fault + LAG_S]
    assert after and all(not np.any(_v(t)) for t in after)
