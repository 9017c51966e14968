"""FlightRuntime against the real shim: the setpoint stream, the hold fallback, the governor.

One shim for the module (``Simulator`` in this process at 3x real time, plain world, no
camera), the pymavlink backend over UDP; each test connects its own autopilot and runtime
and logs to a wall-clock flight log. MAVLink instance 150.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from i2s_flight.app.flightlog import FlightLog, read_log
from i2s_flight.app.runtime import Aborted, FlightRuntime, RuntimeConfig
from i2s_flight.autopilot import Autopilot, open_autopilot
from i2s_flight.camera import CAMERAS
from i2s_flight.camera.replay import write_recording
from i2s_flight.frame_clock import WallClock
from i2s_flight.safety import SafetyLimits
from i2s_flight.types import BodyVelocityCommand, Frame, Intrinsics
from sitl.sim import Simulator
from tests.app._flight import api_url, is_zero, running_sim, vec

INSTANCE = 150
LIMITS = SafetyLimits(
    max_speed_xy_m_s=0.5, max_speed_up_m_s=0.4, max_speed_down_m_s=0.3, max_yaw_rate_rad_s=0.8
)
LOG_LAG_S = 0.02  # a setpoint's log line is written just after it was decided and sent


@pytest.fixture(scope="module")
def sim() -> Iterator[Simulator]:
    with running_sim(INSTANCE, world="plain", speed=3.0) as s:
        yield s


async def _airborne(sim: Simulator) -> Autopilot:
    ap = open_autopilot("mavlink", api_url(INSTANCE))
    await ap.connect(timeout_s=10.0)
    await ap.wait_ready(timeout_s=10.0)
    t = ap.telemetry()
    if not t.in_air:
        await ap.arm()
        await ap.takeoff(1.5, timeout_s=20.0)
    return ap


def _command_for(
    rt: FlightRuntime, v: list[float], yaw_rate: float, source: str
) -> BodyVelocityCommand:
    return BodyVelocityCommand(np.array(v, dtype=float), yaw_rate, rt.now(), source)


async def _stream(
    rt: FlightRuntime, v: list[float], yaw_rate: float, source: str, duration_s: float
) -> None:
    """Refresh one command at 20 Hz (wall) for ``duration_s``, as a skill does."""
    end = time.monotonic() + duration_s
    while time.monotonic() < end:
        rt.command(_command_for(rt, v, yaw_rate, source))
        await asyncio.sleep(0.05)


@pytest.mark.parametrize("rate_hz", [20.0, 50.0])
async def test_stream_sends_at_its_rate_and_holds_once_the_command_ages_out(
    sim: Simulator, tmp_path: Path, rate_hz: float
) -> None:
    period = 1.0 / rate_hz
    cfg = RuntimeConfig(setpoint_rate_hz=rate_hz)
    ap = await _airborne(sim)
    log = FlightLog(tmp_path / "flight.jsonl", clock=time.monotonic, fsync_every=0)
    rt = FlightRuntime(ap, None, LIMITS, log, cfg, keep_intervals=True)
    marks: dict[str, Any] = {}
    speeds: list[float] = []

    async def main(rt: FlightRuntime) -> None:
        await asyncio.sleep(0.3)
        marks["sent_before_offboard"] = rt.stream.sent  # not offboard: nothing is streamed
        await rt.enter_offboard()
        wire0, rejected0, sent0 = (
            sim.endpoint.stats["setpoints"],
            sim.endpoint.stats["setpoints_rejected"],
            rt.stream.sent,
        )
        t0 = time.monotonic()
        while time.monotonic() - t0 < 1.5:
            rt.command(_command_for(rt, [0.3, 0.0, 0.0], 0.0, "test"))
            marks["last_command"] = time.monotonic()
            speeds.append(float(np.linalg.norm(ap.telemetry().v_ned_m_s[:2])))
            await asyncio.sleep(0.05)
        marks["sent_while_commanding"] = rt.stream.sent - sent0
        await asyncio.sleep(2.0)  # no command: the stream holds on its own
        marks["speed_after_hold"] = float(np.linalg.norm(ap.telemetry().v_ned_m_s))
        await rt.leave_offboard()
        marks["sent_in_offboard"] = rt.stream.sent - sent0
        await asyncio.sleep(0.3)
        marks["sent_after_offboard"] = rt.stream.sent - sent0 - marks["sent_in_offboard"]
        marks["wire"] = sim.endpoint.stats["setpoints"] - wire0
        marks["rejected"] = sim.endpoint.stats["setpoints_rejected"] - rejected0

    try:
        await rt.run(main)
    finally:
        log.close()
        await ap.close()

    # 1. The rate: no drift, no bursts; nothing outside offboard.
    assert marks["sent_before_offboard"] == 0 and marks["sent_after_offboard"] == 0
    intervals = np.array(rt.stream.intervals_s)
    assert abs(float(np.median(intervals)) - period) < 0.1 * period, np.median(intervals)
    expected = 1.5 * rate_hz
    assert abs(marks["sent_while_commanding"] - expected) <= 0.1 * expected + 2, marks
    # 2. It reached the vehicle: every one arrived and was accepted (the extra ones are the
    #    backend's proof-of-life stream of enter_offboard still in the shim's queue).
    assert 0 <= marks["wire"] - marks["sent_in_offboard"] <= 3, marks
    assert marks["rejected"] == 0
    assert max(speeds) > 0.2  # the command flew the vehicle
    # 3. The fallback: the command ages out after command_max_age_s, then hold.
    records = read_log(tmp_path / "flight.jsonl", ["setpoint"])
    t_age = marks["last_command"] + cfg.command_max_age_s
    fresh = [r for r in records if marks["last_command"] - 1.0 < r["t_s"] < t_age - 0.01]
    assert fresh and all(r["source"] == "test" for r in fresh)
    aged = [r for r in records if r["t_s"] > t_age + LOG_LAG_S]
    assert len(aged) >= 1.5 * rate_hz
    assert aged[0]["t_s"] <= t_age + period + LOG_LAG_S + 0.03
    assert all(r["source"] == "no_fresh_command" and is_zero(r["requested"]) for r in aged)
    ramp_s = 0.3 / LIMITS.max_accel_m_s2 + 2 * period
    assert all(is_zero(r["sent"]) for r in aged if r["t_s"] > t_age + ramp_s + LOG_LAG_S)
    assert marks["speed_after_hold"] < 0.1  # and the vehicle did stop


REQUESTS: list[tuple[str, list[float], float, str]] = [
    ("too_fast", [5.0, 0.0, 0.0], 0.0, "speed_xy"),
    ("diagonal", [2.0, -2.0, 0.0], 0.0, "speed_xy"),
    ("climb", [0.0, 0.0, -3.0], 0.0, "speed_up"),
    ("sink", [0.0, 0.0, 3.0], 0.0, "speed_down"),
    ("spin", [0.0, 0.0, 0.0], 5.0, "yaw_rate"),
    ("nan_velocity", [math.nan, 0.0, 0.0], 0.0, "nan"),
    ("inf_yaw", [0.0, 0.0, 0.0], math.inf, "nan"),
]


def _within_limits(cmd: dict[str, Any], lim: SafetyLimits) -> bool:
    fwd, right, down, yaw = vec(cmd)
    tol = 1e-9
    return bool(
        np.all(np.isfinite([fwd, right, down, yaw]))
        and math.hypot(fwd, right) <= lim.max_speed_xy_m_s + tol
        and -lim.max_speed_up_m_s - tol <= down <= lim.max_speed_down_m_s + tol
        and abs(yaw) <= lim.max_yaw_rate_rad_s + tol
    )


async def test_every_setpoint_passed_the_governor(sim: Simulator, tmp_path: Path) -> None:
    ap = await _airborne(sim)
    log = FlightLog(tmp_path / "flight.jsonl", clock=time.monotonic, fsync_every=0)
    rt = FlightRuntime(ap, None, LIMITS, log, RuntimeConfig(setpoint_rate_hz=20.0))
    speeds: list[float] = []
    marks: dict[str, int] = {}

    async def sample() -> None:
        while True:
            speeds.append(float(np.linalg.norm(ap.telemetry().v_ned_m_s[:2])))
            await asyncio.sleep(0.02)

    async def main(rt: FlightRuntime) -> None:
        await rt.enter_offboard()
        rejected0 = sim.endpoint.stats["setpoints_rejected"]
        sampler = asyncio.create_task(sample())
        try:
            for source, v, yaw, _ in REQUESTS:
                await _stream(rt, v, yaw, source, 0.6)
        finally:
            sampler.cancel()
        await _stream(rt, [0.0, 0.0, 0.0], 0.0, "stop", 0.4)
        await rt.leave_offboard()
        await asyncio.sleep(0.2)
        marks["rejected"] = sim.endpoint.stats["setpoints_rejected"] - rejected0

    try:
        await rt.run(main)
    finally:
        log.close()
        await ap.close()

    records = read_log(tmp_path / "flight.jsonl", ["setpoint"])
    assert len(records) >= 20 * 0.6 * len(REQUESTS) * 0.8
    # 1. Nothing beyond the limits was ever sent, whatever was asked.
    bad = [r for r in records if not _within_limits(r["sent"], LIMITS)]
    assert not bad, bad[:3]
    # 2. Each bad request was clipped, and says why; a non-finite one became a hold.
    for source, _, _, reason in REQUESTS:
        mine = [r for r in records if r["source"] == source]
        assert mine, f"no setpoint carried {source}"
        assert all(r["clipped"] and reason in r["reasons"] for r in mine), (source, mine[:2])
        if reason == "nan":
            assert all(r["reasons"] == ["nan"] and is_zero(r["sent"]) for r in mine)
    # 3. The velocity changed at most max_accel per second between setpoints, except into
    #    a hold on bad input (which is immediate by design).
    for a, b in zip(records, records[1:], strict=False):
        if "nan" in b["reasons"] or "nan" in a["reasons"]:
            continue
        dt = b["t_s"] - a["t_s"] + LOG_LAG_S
        dv = float(np.linalg.norm(vec(b["sent"])[:3] - vec(a["sent"])[:3]))
        assert dv <= LIMITS.max_accel_m_s2 * dt + 1e-6, (a, b)
    # 4. And on the vehicle: the shim refused nothing (no NaN reached it), and it never flew
    #    faster than the limit (plus its controller's overshoot).
    assert marks["rejected"] == 0
    assert max(speeds) <= LIMITS.max_speed_xy_m_s + 0.1, max(speeds)
    assert max(speeds) > 0.3  # the clipped requests still flew it


async def test_abort_cancels_the_running_skill_and_commands_hold() -> None:
    ap = open_autopilot("mavlink", api_url(INSTANCE))  # never connected: only its clock is used
    rt = FlightRuntime(ap, None, LIMITS)
    cancelled = asyncio.Event()

    async def skill() -> str:
        try:
            await asyncio.sleep(30.0)
        except asyncio.CancelledError:
            cancelled.set()
            raise
        return "finished"

    asyncio.get_running_loop().call_later(0.1, rt.abort, "operator")
    t0 = time.monotonic()
    with pytest.raises(Aborted, match="operator"):
        await rt.abortable(skill())
    assert time.monotonic() - t0 < 1.0
    assert cancelled.is_set()
    with pytest.raises(Aborted):  # it stays pending until cleared
        rt.check()
    rt.clear_abort()
    rt.check()
    assert await rt.abortable(asyncio.sleep(0.01, result="ok")) == "ok"


# --- the camera pump --------------------------------------------------------------------


async def _connected() -> Autopilot:
    ap = open_autopilot("mavlink", api_url(INSTANCE))
    await ap.connect(timeout_s=10.0)
    return ap


@pytest.fixture
def recording(tmp_path: Path) -> Path:
    K = Intrinsics.from_fov(16, 16, 60.0)
    frames = [Frame(np.full((16, 16, 3), 40 * i, np.uint8), 0.1 * i, K, index=i) for i in range(5)]
    return write_recording(tmp_path / "rec", frames)


@pytest.mark.timeout(60)
async def test_run_returns_when_the_mission_ends_while_frames_pour_in(
    sim: Simulator, recording: Path
) -> None:
    """Regression: the pump's wait swallowed the TaskGroup's cancel when a frame arrived at
    the same moment (asyncio.wait_for before Python 3.12), and run() never returned."""
    ap = await _connected()
    try:
        for _ in range(20):
            async with CAMERAS.create("replay", path=recording, rate_hz=200.0, loop=True) as cam:
                rt = FlightRuntime(ap, cam, LIMITS)
                task = asyncio.ensure_future(rt.run(lambda rt: asyncio.sleep(0.03, result="done")))
                done, _ = await asyncio.wait({task}, timeout=2.0)
                assert done, "run() did not return: a task of its TaskGroup ignored the cancel"
                assert task.result() == "done"
                assert cam.stats().received > 0
    finally:
        await ap.close()


@pytest.mark.timeout(60)
async def test_a_camera_that_ends_leaves_the_loop_running(
    sim: Simulator, recording: Path, tmp_path: Path
) -> None:
    """Regression: once frames() ended (a finite source, a closed camera) the pump spun
    without ever yielding, freezing the stream and the watchdog with it."""
    ap = await _connected()
    log = FlightLog(tmp_path / "flight.jsonl", clock=time.monotonic, fsync_every=0)
    async with CAMERAS.create("replay", path=recording, rate_hz=100.0) as cam:
        rt = FlightRuntime(ap, cam, LIMITS, log)
        ticks = []

        async def main(rt: FlightRuntime) -> int:
            for _ in range(20):  # 0.4 s: the 5 frames are over after 0.05 s
                ticks.append(time.monotonic())
                await asyncio.sleep(0.02)
            return len(ticks)

        try:
            assert await asyncio.wait_for(rt.run(main), 5.0) == 20
        finally:
            await ap.close()
    log.close()
    assert max(np.diff(ticks)) < 0.2
    events = [r["message"] for r in read_log(tmp_path / "flight.jsonl", ["event"])]
    assert "camera ended: no more frames" in events


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("setpoint_rate_hz", 60.0),
        ("setpoint_rate_hz", 0.5),
        ("camera_stale_s", 0.0),
        ("heartbeat_lost_s", math.nan),
    ],
)
def test_runtime_config_refuses_bad_values_naming_the_field(field: str, value: float) -> None:
    with pytest.raises(ValueError, match=f"RuntimeConfig.{field}"):
        RuntimeConfig(**{field: value})


class _Clock:
    """The two clocks the staleness check reads: the autopilot's and the camera's wall age."""

    clock = WallClock()  # Autopilot.clock

    def __init__(self) -> None:
        self.sim_s = 0.0
        self.wall_age_s = 0.0

    def telemetry(self) -> Any:
        from types import SimpleNamespace

        return SimpleNamespace(stamp_s=self.sim_s)

    def age_s(self) -> float:
        return self.wall_age_s


def test_lockstep_staleness_is_judged_on_the_sim_clock_with_a_wall_backstop() -> None:
    clock = _Clock()
    cfg = RuntimeConfig(camera_stale_s=0.5, camera_stale_clock="sim", camera_stale_backstop_s=10.0)
    rt = FlightRuntime(clock, clock, SafetyLimits(), config=cfg)  # type: ignore[arg-type]
    K = Intrinsics.from_fov(8, 8, 60.0)
    rt._frame = Frame(rgb=np.zeros((8, 8, 3), np.uint8), stamp_s=20.0, intrinsics=K, index=7)
    # A starved CPU: 3 s of wall time without a frame, but the simulation stood still too.
    clock.sim_s, clock.wall_age_s = 20.1, 3.0
    assert rt.camera_stale() == (False, "no frame for 0.10 s of sim time (limit 0.5 s)")
    # The camera stopped while the simulation ran on: stale in sim time.
    clock.sim_s, clock.wall_age_s = 20.6, 0.2
    stale, why = rt.camera_stale()
    assert stale and "0.60 s of sim time" in why
    # The simulator froze altogether: the wall backstop.
    clock.sim_s, clock.wall_age_s = 20.1, 10.5
    stale, why = rt.camera_stale()
    assert stale and "backstop" in why
    # The default stays on the wall clock.
    wall = FlightRuntime(clock, clock, SafetyLimits())  # type: ignore[arg-type]
    clock.wall_age_s = 0.6
    assert wall.camera_stale()[0]
    with pytest.raises(ValueError, match="camera_stale_clock"):
        RuntimeConfig(camera_stale_clock="gps")
