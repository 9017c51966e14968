"""Control-loop timing of the real runtime against the SITL shim in its own process.

Prints, per setpoint rate (20 Hz, 50 Hz) and per foresight load (none; a slow foresight
imagining 2 s per subgoal with numpy work in a worker thread, as a torch model would;
the same with pure-Python work, which holds the GIL; one that only sleeps):

- setpoint interval jitter: ``|interval - period|`` between consecutive setpoints as the
  backend sent them (median, p99, max) and the number of late ones (> 1.5 periods);
- frame-to-setpoint latency: from a frame's arrival in the app (the camera's receive
  stamp) to the first setpoint sent that carries the controller's output for that frame
  (median, p99), and the controller's own share (median).

The goal: a 50 Hz stream whose p99 jitter stays under 5 ms, and that the foresight never
disturbs.

The flight recording's cost (``--recording``, on by default): two more 50 Hz cases in the
same run, both writing the JSONL flight log as a mission does (a ``servo`` record per
step), one also recording ``flight.rrd`` (:class:`~i2s_flight.app.recorder.LiveRecorder`:
its taps on the log and the camera, its worker thread). Their servo step (a frame handed
to the skill -> the controller's command sent and the step logged) is compared, and so is
the time the taps themselves take on the loop per step. Goal: < 5 % of the step. The shim runs in real time (not lockstep) in a child process, so it does not
take the app's GIL; the app is the real one: ``mavlink`` autopilot over UDP,
``zenoh_stream`` camera, :class:`FlightRuntime`, a registered controller (``rtvs``).

    python benchmarks/control_loop.py [--seconds 8] [--size 64] [--controller rtvs] [--json PATH]

The SITL takes a free PX4 instance in ``$I2S_SITL_INSTANCES`` (default 230-239, the
benchmarks' range, apart from the tests' and the missions').
"""

from __future__ import annotations

import argparse
import asyncio
import inspect
import math
import os
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

if __package__ in (None, ""):  # run as a script: make ``benchmarks`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.metrics import Metric, add_json_option, write_json
from i2s_flight.app.embedded_sitl import INSTANCES_ENV, EmbeddedSitl, SitlOptions
from i2s_flight.app.runtime import FlightRuntime, RuntimeConfig
from i2s_flight.autopilot import Autopilot, open_autopilot
from i2s_flight.camera import CAMERAS, Camera
from i2s_flight.foresight.base import Observation, Subgoal
from i2s_flight.frames import CameraMount
from i2s_flight.link.config import ZenohSettings, open_session
from i2s_flight.safety import SafetyLimits
from i2s_flight.servo.base import CONTROLLERS, Controller, ServoObservation
from i2s_flight.servo.dof import DofSpec, body_command_from_twist
from i2s_flight.types import BodyVelocityCommand, Intrinsics, Twist

RATES_HZ = (20.0, 50.0)
LIMITS = SafetyLimits(max_speed_xy_m_s=0.3, max_alt_m=3.0)


# --- a slow foresight ---------------------------------------------------------------------


def _numpy_work(seconds: float) -> None:
    """BLAS work (releases the GIL, like a torch forward pass) for ``seconds``."""
    a = np.random.default_rng(0).standard_normal((256, 256))
    end = time.perf_counter() + seconds
    while time.perf_counter() < end:
        a = np.tanh(a @ a.T / 256.0)


def _python_work(seconds: float) -> None:
    """Pure-Python work: holds the GIL between the interpreter's switch intervals."""
    end, x = time.perf_counter() + seconds, 0
    while time.perf_counter() < end:
        for i in range(1000):
            x = (x + i * i) % 1_000_003


class SlowForesight:
    """A Foresight that takes ``seconds`` per subgoal: ``work`` in a worker thread
    (``numpy`` or ``python``), or ``sleep`` on the event loop."""

    privileged = False

    def __init__(self, work: str, seconds: float = 2.0) -> None:
        self.name = f"slow-{work}"
        self.work, self.seconds = work, seconds
        self.subgoals = 0

    def reset(self) -> None:
        self.subgoals = 0

    async def imagine(self, observation: Observation, prompt: str) -> Subgoal:
        if self.work == "sleep":
            await asyncio.sleep(self.seconds)
        else:
            job = _numpy_work if self.work == "numpy" else _python_work
            await asyncio.to_thread(job, self.seconds)
        self.subgoals += 1
        return Subgoal(observation.rgb.copy(), observation.frame.stamp_s, self.name)

    async def close(self) -> None:
        pass


# --- measuring ----------------------------------------------------------------------------


class TimedAutopilot:
    """The real autopilot; every setpoint's send time (monotonic) and source are kept."""

    def __init__(self, inner: Autopilot) -> None:
        self.inner = inner
        self.name = inner.name
        self.sends: list[tuple[float, str]] = []

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)

    async def send_velocity_body(self, cmd: BodyVelocityCommand) -> None:
        await self.inner.send_velocity_body(cmd)
        self.sends.append((time.monotonic(), cmd.source))


@dataclass
class Case:
    rate_hz: float
    foresight: str
    log: str = ""  # "", "jsonl" (the flight log) or "jsonl+rrd" (and the recording)
    sends: list[tuple[float, str]] = field(default_factory=list)
    arrivals: dict[int, float] = field(default_factory=dict)  # frame index -> arrival
    controller_s: list[float] = field(default_factory=list)
    step_s: list[float] = field(default_factory=list)  # frame to the skill -> command + log
    tap_s: float = 0.0  # time spent in the recorder's taps on the loop (jsonl+rrd)
    dropped: int = 0  # items the recorder's full queue dropped
    subgoals: int = 0

    @property
    def label(self) -> str:
        return self.foresight + (f", {self.log}" if self.log else "")

    def jitter_ms(self) -> np.ndarray:
        t = np.array([s for s, _ in self.sends])
        return np.abs(np.diff(t) - 1.0 / self.rate_hz) * 1e3

    def latency_ms(self) -> np.ndarray:
        first: dict[int, float] = {}
        for t, source in self.sends:
            if source.startswith("ctl:"):
                first.setdefault(int(source[4:]), t)
        return np.array([(first[i] - a) * 1e3 for i, a in self.arrivals.items() if i in first])


def _pct(x: np.ndarray, q: float) -> float:
    return float(np.percentile(x, q)) if len(x) else math.nan


async def _servo(
    rt: FlightRuntime,
    camera: Camera,
    controller: Controller | None,
    goal: np.ndarray,
    case: Case,
    until: float,
    flight_log: Any = None,
) -> None:
    """One controller step per frame (in a worker thread, as imagine_servo does; None: a
    zero command at once, the runtime alone); each command is tagged with its frame's
    index so the stream's sends can be matched to it."""
    takes_attitude = (
        controller is not None and "R_level_body" in inspect.signature(controller.step).parameters
    )
    last, previous = -1, None
    step = 0
    with rt.consume_frames():
        while time.monotonic() < until:
            frame = await rt.next_frame(last, timeout_s=1.0)
            t_step = time.perf_counter()
            last = frame.index
            newest = camera.latest_nowait()
            if newest is not None and newest.index == frame.index:
                case.arrivals[frame.index] = time.monotonic() - camera.age_s()
            t0 = time.monotonic()
            if controller is None:
                twist = Twist(np.zeros(3), np.zeros(3), "body_frd")
            else:
                kw: dict[str, Any] = {"R_level_body": np.eye(3)} if takes_attitude else {}
                out = await asyncio.to_thread(
                    controller.step, ServoObservation(frame, goal, previous), **kw
                )
                twist = out.twist
            case.controller_s.append(time.monotonic() - t0)
            if np.all(np.isfinite(twist.v_m_s)) and np.all(np.isfinite(twist.w_rad_s)):
                rt.command(body_command_from_twist(twist, rt.now(), f"ctl:{frame.index}"))
            if flight_log is not None:  # as imagine_servo logs each step
                flight_log.servo(step=step, subgoal=0, photometric_error=0.0, twist=twist)
                step += 1
            case.step_s.append(time.perf_counter() - t_step)
            rt.frame_done(frame)
            previous = frame


async def _imagine_forever(rt: FlightRuntime, foresight: SlowForesight) -> None:
    while True:
        frame = rt._frame
        if frame is None:
            await asyncio.sleep(0.05)
            continue
        await foresight.imagine(Observation(frame), "cross the door")


async def _run_case(
    ap: TimedAutopilot,
    camera: Camera,
    controller: Controller | None,
    case: Case,
    seconds: float,
    warmup_s: float,
) -> None:
    flight_log, recorder, tmp = None, None, None
    if case.log:
        from i2s_flight.app.flightlog import FlightLog

        tmp = tempfile.TemporaryDirectory()
        flight_log = FlightLog(Path(tmp.name) / "flight.jsonl", clock=time.monotonic)
    if case.log == "jsonl+rrd":
        recorder = _timed_recorder(Path(tmp.name) if tmp else Path("."), case)
        flight_log.listeners.append(recorder.on_record)  # type: ignore[union-attr]
        camera = recorder.tee(camera)
    rt = FlightRuntime(ap, camera, LIMITS, flight_log, RuntimeConfig(setpoint_rate_hz=case.rate_hz))  # type: ignore[arg-type]
    foresight = SlowForesight(case.foresight) if case.foresight != "none" else None

    async def main(rt: FlightRuntime) -> None:
        await rt.enter_offboard()
        frame = await rt.next_frame(-1, timeout_s=2.0)
        goal = np.ascontiguousarray(np.roll(frame.rgb, 2, axis=1))  # a reachable, nearby view
        side = asyncio.create_task(_imagine_forever(rt, foresight)) if foresight else None
        try:
            t0 = time.monotonic()
            await _servo(
                rt,
                camera,
                controller,
                goal,
                Case(case.rate_hz, case.foresight),
                t0 + warmup_s,
                flight_log,
            )
            n0 = len(ap.sends)
            case.tap_s = 0.0
            await _servo(rt, camera, controller, goal, case, t0 + warmup_s + seconds, flight_log)
            case.sends = ap.sends[n0:]
        finally:
            if side is not None:
                side.cancel()
                await asyncio.gather(side, return_exceptions=True)
        rt.hold("hold")
        await asyncio.sleep(0.5)
        await rt.leave_offboard()

    await rt.run(main)
    case.subgoals = foresight.subgoals if foresight else 0
    if recorder is not None:
        case.dropped = recorder.dropped
        await asyncio.to_thread(recorder.close)
    if flight_log is not None:
        await asyncio.to_thread(flight_log.close)
    if tmp is not None:
        tmp.cleanup()


def _timed_recorder(folder: Path, case: Case) -> Any:
    """A LiveRecorder whose taps add the time they take on the loop to ``case.tap_s``."""
    from i2s_flight.app.recorder import LiveRecorder

    recorder = LiveRecorder(folder, clock=time.monotonic)
    for name in ("on_record", "on_frame"):
        tap = getattr(recorder, name)

        def timed(item: Any, tap: Any = tap) -> None:
            t0 = time.perf_counter()
            tap(item)
            case.tap_s += time.perf_counter() - t0

        setattr(recorder, name, timed)
    return recorder


async def measure(
    seconds: float,
    size: int,
    controller_name: str,
    warmup_s: float,
    loads: list[str],
    recording: bool = True,
) -> list[Case]:
    os.environ.setdefault(INSTANCES_ENV, "230-239")
    with tempfile.TemporaryDirectory() as tmp:
        sitl = EmbeddedSitl(
            SitlOptions(
                world="door-easy",
                seed=1,
                lockstep=False,
                speed=1.0,
                width=size,
                height=size,
                rate_hz=30.0,
            ),
            record_path=Path(tmp) / "judge.json",
        )
        sitl.start()
        session = open_session(ZenohSettings.client(sitl.zenoh_endpoint))
        ap = TimedAutopilot(open_autopilot("mavlink", sitl.url))
        camera = CAMERAS.create(
            "zenoh", session=session, intrinsics=Intrinsics.from_fov(size, size, 60.0)
        )
        controller = (
            None
            if controller_name == "none"
            else CONTROLLERS.create(
                controller_name, dof=DofSpec.multirotor4(CameraMount().T_body_cam), seed=0
            )
        )
        cases = [Case(rate, load) for rate in RATES_HZ for load in loads]
        if recording:
            cases += [Case(50.0, "none", "jsonl"), Case(50.0, "none", "jsonl+rrd")]
        try:
            await ap.connect(timeout_s=20.0)
            await ap.wait_ready(timeout_s=20.0)
            await camera.start()
            await ap.arm()
            await ap.takeoff(1.2, timeout_s=30.0)
            for case in cases:
                if controller is not None:
                    controller.reset(0)
                await _run_case(ap, camera, controller, case, seconds, warmup_s)
            await ap.land(timeout_s=60.0)
        finally:
            await camera.close()
            await ap.close()
            session.close()
            sitl.stop()
    return cases


def report(cases: list[Case], title: str, console: Console) -> bool:
    table = Table(
        title=title,
        caption="jitter: |interval - period| of the sent setpoints; late: > 1.5 periods; lat: frame arrival -> first setpoint carrying its command; ctl: controller step",
    )
    cols = (
        "rate", "foresight", "sent", "jit med ms", "jit p99 ms", "jit max ms", "late",
        "lat med ms", "lat p99 ms", "ctl med ms", "subgoals",
    )  # fmt: skip
    for c in cols:
        table.add_column(c, justify="right")
    ok = True
    for case in cases:
        j, lat = case.jitter_ms(), case.latency_ms()
        late = int(np.sum(j > 0.5e3 / case.rate_hz))
        table.add_row(
            f"{case.rate_hz:g} Hz",
            case.label,
            str(len(case.sends)),
            f"{_pct(j, 50):.2f}",
            f"{_pct(j, 99):.2f}",
            f"{float(j.max()) if len(j) else math.nan:.2f}",
            str(late),
            f"{_pct(lat, 50):.1f}",
            f"{_pct(lat, 99):.1f}",
            f"{_pct(np.array(case.controller_s) * 1e3, 50):.1f}",
            str(case.subgoals),
        )
        if case.rate_hz == 50.0 and not _pct(j, 99) < 5.0:
            ok = False
    console.print(table)
    verdict = "[green]met[/green]" if ok else "[red]not met[/red]"
    console.print(f"goal (50 Hz, p99 jitter < 5 ms, whatever the foresight does): {verdict}")
    cost = recording_cost(cases)
    if cost is not None:
        good = cost["step_ratio"] < 0.05 and cost["tap_share"] < 0.05
        console.print(
            f"recording (flight.rrd) in the servo step, 50 Hz: median step "
            f"{cost['step_ms']:.2f} ms with it vs {cost['base_ms']:.2f} ms without "
            f"({cost['step_ratio']:+.1%}); its taps on the loop {cost['tap_us']:.0f} us per step "
            f"({cost['tap_share']:.2%} of the step); {cost['dropped']:.0f} items dropped. "
            f"Goal < 5 %: {'[green]met[/green]' if good else '[red]not met[/red]'}"
        )
    return ok


def recording_cost(cases: list[Case]) -> dict[str, float] | None:
    """The recording's cost in the servo step, as ratios within one run: the median step
    with the recording against the one with the JSONL log only, and the taps' own time on
    the loop per step against the step."""
    by = {c.log: c for c in cases if c.log}
    base, rec = by.get("jsonl"), by.get("jsonl+rrd")
    if base is None or rec is None or not base.step_s or not rec.step_s:
        return None
    base_ms = float(np.median(base.step_s)) * 1e3
    step_ms = float(np.median(rec.step_s)) * 1e3
    tap_us = rec.tap_s / len(rec.step_s) * 1e6
    return {
        "base_ms": base_ms,
        "step_ms": step_ms,
        "step_ratio": step_ms / base_ms - 1.0,
        "tap_us": tap_us,
        "tap_share": tap_us / 1e3 / step_ms,
        "dropped": float(rec.dropped),
    }


def metrics(cases: list[Case]) -> list[Metric]:
    """p99 jitter and median latency per case; with a foresight load, compared with the
    same rate without one (measured in the same run)."""
    out = []
    loads = {c.foresight for c in cases}
    for what, series, q in (
        ("setpoint jitter p99", Case.jitter_ms, 99.0),
        ("frame->setpoint median", Case.latency_ms, 50.0),
    ):
        for c in cases:
            name = f"{what}, {c.rate_hz:g} Hz, foresight {{}}"
            ref = name.format("none") if c.label != "none" and "none" in loads else None
            out.append(Metric(name.format(c.label), _pct(series(c), q), "ms", ref))
    late = sum(int(np.sum(c.jitter_ms() > 0.5e3 / c.rate_hz)) for c in cases)
    out.append(Metric("late setpoints (> 1.5 periods), all cases", float(late), "count"))
    cost = recording_cost(cases)
    if cost is not None:
        out.append(Metric("servo step median, 50 Hz, jsonl", cost["base_ms"], "ms"))
        out.append(
            Metric(
                "servo step median, 50 Hz, jsonl+rrd",
                cost["step_ms"],
                "ms",
                "servo step median, 50 Hz, jsonl",
            )
        )
        out.append(Metric("recording taps per servo step", cost["tap_us"], "us"))
        out.append(Metric("recording taps share of the servo step", cost["tap_share"] * 100, "%"))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--seconds", type=float, default=8.0, help="measured seconds per case")
    ap.add_argument("--warmup", type=float, default=1.0, help="unmeasured seconds before each case")
    ap.add_argument("--size", type=int, default=64, help="camera image size (square)")
    ap.add_argument(
        "--controller", default="rtvs", help="a registered controller, or none (the runtime alone)"
    )
    ap.add_argument("--loads", default="none,numpy,python,sleep", help="foresight loads to run")
    ap.add_argument(
        "--no-recording",
        action="store_true",
        help="skip the two cases that measure the flight recording's cost",
    )
    ap.add_argument(
        "--switch-interval-ms",
        type=float,
        default=None,
        help="sys.setswitchinterval (Python's default: 5 ms)",
    )
    add_json_option(ap)
    args = ap.parse_args()
    if args.switch_interval_ms is not None:
        sys.setswitchinterval(args.switch_interval_ms / 1e3)
    loads = args.loads.split(",")
    cases = asyncio.run(
        measure(args.seconds, args.size, args.controller, args.warmup, loads, not args.no_recording)
    )
    title = (
        f"Control loop vs the SITL shim in its own process: {args.size}x{args.size}, {args.controller}, "
        f"GIL switch interval {sys.getswitchinterval() * 1e3:g} ms, {os.cpu_count()} CPUs"
    )
    ok = report(cases, title, Console(width=150))
    write_json(
        args.json,
        "control_loop",
        metrics(cases),
        goal_met=ok,
        controller=args.controller,
        size_px=args.size,
        seconds_per_case=args.seconds,
    )


if __name__ == "__main__":
    main()
