"""The soak: repeated door missions for a given wall time, faults injected at random.

1. Start the rig (lockstep SITL, fault proxy, ground station, Zenoh) and the RSS sampler.
2. Until the time is up: put the vehicle on the ground (the reset, faults off), pick a
   start point, plan this mission's faults (seeded), fly it with the faults injected,
   then wait until the ground station sees it landed or holding (``settle``).
3. Stop everything and check the invariants from the logs (:mod:`soak.check`).

One progress line per mission and per fault. Output folder (``--out``)::

    soak.jsonl     config, missions, faults (start/end, wall and sim), rss samples, resets
    gcs.jsonl      what the autopilot said on its ground-station link
    missions/<timestamp>_soak_NNN/flight.jsonl, mission.yaml
    app.log        the app's log lines; report.txt / report.json the invariant report
"""

from __future__ import annotations

import asyncio
import gc
import logging
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from i2s_flight.app.run_folder import RunFolder
from i2s_flight.autopilot import AutopilotError, open_autopilot
from soak.inject import FaultTargets, Injector
from soak.jsonl import JsonlWriter
from soak.memory import idle_rss_mb, rss_mb, sample_rss
from soak.mission import SoakEnv, fly_mission, launch_spot_ned_m, mission_yaml, start_point
from soak.proxy import LinkFaults
from soak.rig import Rig
from soak.schedule import ScheduleConfig, plan_faults
from soak.view import RETURN_SETTLE_S, SETTLE_S, VehicleView, held_safely, returning
from soak.wrappers import FaultSwitch

log = logging.getLogger(__name__)


RESET_TIMEOUT_S = 90.0
MIN_MISSION_S = 20.0  # no new mission this close to the end: it could not get anywhere
FIRST_HEARTBEAT_S = 15.0
#: A mission takes off no nearer a wall than this: more than the autopilot's estimate
#: error (1 m) plus the vehicle's half-width.
LAUNCH_CLEARANCE_M = 1.3
#: A shorter move is not flown: within the goto's own 0.3 m tolerance of where it rests.
MIN_MOVE_M = 0.25
#: How far a mission that servoed to the door backs away from it before landing.
BACK_OFF_M = 1.5


@dataclass
class SoakOptions:
    minutes: float = 10.0
    seed: int = 0
    out: Path = Path("runs/soak")
    size: int = 64
    fps: float = 15.0
    rss_period_s: float = 5.0
    max_rss_slope_mb_min: float = 1.0
    schedule: ScheduleConfig = field(default_factory=ScheduleConfig)

    def __post_init__(self) -> None:
        if not (math.isfinite(self.minutes) and self.minutes > 0):
            raise ValueError(f"--minutes: expected a number of minutes > 0, got {self.minutes!r}")
        if self.size not in (64, 128, 256):
            raise ValueError(f"--size: expected 64, 128 or 256 pixels, got {self.size!r}")
        if not (self.rss_period_s > 0 and self.max_rss_slope_mb_min > 0):
            raise ValueError(
                f"--rss-period-s and --max-rss-slope: must be > 0, got {self.rss_period_s!r}, "
                f"{self.max_rss_slope_mb_min!r}"
            )


class Soak:
    def __init__(self, opts: SoakOptions, say: Callable[[str], None]) -> None:
        self.opts = opts
        self._say = say
        self.t0 = time.monotonic()
        opts.out.mkdir(parents=True, exist_ok=True)
        self.soaklog = JsonlWriter(opts.out / "soak.jsonl")
        self.gcslog = JsonlWriter(opts.out / "gcs.jsonl")
        self.targets = FaultTargets(
            link=LinkFaults(), camera=FaultSwitch(), foresight=FaultSwitch()
        )
        self.rng = np.random.default_rng([opts.seed, 3])
        self.next_fault_id = 0
        self.moves = 0  # fault-free flights clear of a wall, between missions
        self.rig: Rig | None = None
        self.deadline = self.t0 + opts.minutes * 60.0

    def say(self, line: str) -> None:
        self._say(f"[{time.monotonic() - self.t0:7.1f}s] {line}")

    async def run(self) -> None:
        o = self.opts
        self.soaklog.write("config", options=asdict(o))
        self.rig = await Rig.start(
            seed=o.seed, size=o.size, fps=o.fps, out=o.out, gcslog=self.gcslog
        )
        self.targets.link = self.rig.proxy.faults
        rig = self.rig
        self.say(
            f"soak: {o.minutes:g} min, seed {o.seed}, {o.size} px lockstep SITL instance "
            f"{rig.sitl.instance} (pid {rig.sitl.pid}), app {rig.app_url}, out {o.out}"
        )
        # Freeze what start-up allocated (as the CLI does) so collections stay short.
        gc.collect()
        gc.freeze()
        rss = asyncio.create_task(
            sample_rss(self.soaklog, o.rss_period_s, self._shim_pid), name="rss"
        )
        try:
            index = 0
            while time.monotonic() < self.deadline - MIN_MISSION_S:
                await self._reset()
                await self._mission(index)
                index += 1
            self.say(f"soak: time is up after {index} missions")
        finally:
            rss.cancel()
            await asyncio.gather(rss, return_exceptions=True)
            self.soaklog.write(
                "soak_end", proxy=self.rig.proxy.stats, gcs_foreign=self.rig.gcs.foreign
            )
            await self.rig.stop()
            self.soaklog.close()
            self.gcslog.close()

    def _shim_pid(self) -> int | None:
        return self.rig.sitl.pid if self.rig is not None else None

    async def _mission(self, index: int) -> None:
        rig = self.rig
        assert rig is not None
        view = rig.gcs.view
        here = np.array(view.p_ned_m[:2]) if view.p_ned_m is not None else np.zeros(2)
        start = start_point(self.rng, rig.door_center_ned_m, rig.door_normal_ne)
        offset = start - here
        back = -BACK_OFF_M * rig.door_normal_ne
        text = mission_yaml(
            index,
            app_url=rig.app_url,
            endpoint=rig.sitl.zenoh_endpoint,
            size=self.opts.size,
            fps=self.opts.fps,
            goto_ned_m=(float(offset[0]), float(offset[1]))
            if np.linalg.norm(offset) > 0.2
            else None,
            back_off_ned_m=(float(back[0]), float(back[1])),
        )
        plan = plan_faults(self.opts.seed, index, self.opts.schedule)
        run = RunFolder(self.opts.out / "missions", f"soak_{index:03d}")
        env = SoakEnv(rig.session, rig.app_url, self.targets)
        injector = Injector(
            self.targets, self.soaklog, rig.clock, self.say, index, self.next_fault_id
        )
        # Between missions the app is idle: what it retains then is judged for a leak.
        pid = self._shim_pid()
        app_mb = idle_rss_mb()
        self.soaklog.write(
            "rss_idle",
            mission=index,
            app_mb=app_mb,
            shim_pid=pid,
            shim_mb=rss_mb(pid) if pid is not None else None,
        )
        self.soaklog.write(
            "mission_start",
            mission=index,
            run_dir=str(run.path),
            sim_s=_finite(rig.clock()),
            start_ned_m=start,
            plan=[f.to_json() for f in plan],
        )
        self.say(
            f"mission {index} start: from ({here[0]:.2f}, {here[1]:.2f}) to ({start[0]:.2f}, "
            f"{start[1]:.2f}) m, {len(plan)} faults planned; app {app_mb or math.nan:.1f} MB"
        )
        result = await fly_mission(index, text, plan, env, run, injector, self.deadline)
        self.next_fault_id = injector.next_id
        settled = await self._settle()
        self.soaklog.write(
            "mission_end",
            mission=index,
            sim_s=_finite(rig.clock()),
            settled=settled,
            faults_fired=len(injector.fired),
            **result.to_json(),
        )
        what = result.failure or "all steps done"
        self.say(
            f"mission {index} end: {result.outcome} ({what[:90]}) safe_end={result.safe_end or '-'}"
            f" faults={len(injector.fired)} setpoints={result.setpoints_sent} "
            f"{result.t_end_wall - result.t_start_wall:.1f} s; vehicle "
            f"{'landed or holding' if settled else 'NOT settled'} ({rig.gcs.view.text()})"
        )

    async def _settle(self) -> bool:
        """Wait until the ground station sees the vehicle landed or holding (or time out);
        longer once the autopilot flies its Return (see :data:`RETURN_SETTLE_S`)."""
        assert self.rig is not None
        view = self.rig.gcs.view
        t0 = time.monotonic()
        returned = False

        def done() -> bool:
            nonlocal returned
            returned = returned or returning(view)
            limit_s = RETURN_SETTLE_S if returned else SETTLE_S
            return held_safely(view) or time.monotonic() - t0 >= limit_s

        await _poll(done, RETURN_SETTLE_S)
        return held_safely(view)

    async def _reset(self) -> None:
        """On the ground and disarmed before the next mission; faults off. A crashed vehicle
        cannot fly again: the simulator is restarted. One resting near a wall is flown to
        a clear spot first (:meth:`_move_clear`)."""
        rig = self.rig
        assert rig is not None
        self.targets.clear_all()
        await _heard(rig)  # a fresh simulator: the ground station hears it
        view = rig.gcs.view
        if view.crashed:
            await self._restart("the vehicle crashed")
            return
        if not view.on_ground_disarmed:
            await self._land(view)
        rest = rig.gcs.view.p_ned_m
        if rig.gcs.view.on_ground_disarmed and rest is not None:
            spot = launch_spot_ned_m(
                rest,
                rig.door_center_ned_m,
                rig.door_normal_ne,
                rig.bounds_ned_m,
                LAUNCH_CLEARANCE_M,
            )
            move = spot - np.asarray(rest[:2], dtype=float)
            if float(np.linalg.norm(move)) > MIN_MOVE_M:
                # Taking off here for a mission, the autopilot's estimate (up to 1 m off
                # the truth, as a real PX4's) let a hover drift into a wall (soak seed 0,
                # mission 8; seed 1, mission 13). As an operator would, the soak flies it
                # to a clear spot first, with no faults.
                await self._move_clear(move)

    async def _move_clear(self, move: np.ndarray) -> None:
        rig = self.rig
        assert rig is not None
        self.say(
            f"reset: the vehicle rests less than {LAUNCH_CLEARANCE_M:g} m from a wall; "
            f"flying it {np.linalg.norm(move):.2f} m to a clear spot"
        )
        self.moves += 1
        text = mission_yaml(
            self.moves,
            app_url=rig.app_url,
            endpoint=rig.sitl.zenoh_endpoint,
            size=self.opts.size,
            fps=self.opts.fps,
            goto_ned_m=(float(move[0]), float(move[1])),
            servo=False,
        )
        run = RunFolder(self.opts.out / "resets", f"move_{self.moves:03d}")
        injector = Injector(self.targets, self.soaklog, rig.clock, self.say, -1, 0)
        env = SoakEnv(rig.session, rig.app_url, self.targets)
        result = await fly_mission(-self.moves, text, [], env, run, injector, self.deadline)
        self.soaklog.write(
            "reset", action="move_clear", move_ned_m=[float(x) for x in move], **result.to_json()
        )
        if result.outcome != "ok":
            self.say(f"reset: moving clear: {result.outcome} ({result.failure[:90]})")
        await _poll(lambda: held_safely(rig.gcs.view), SETTLE_S)

    async def _restart(self, why: str) -> None:
        self.say(f"reset: {why}; restarting the SITL")
        self.soaklog.write("reset", action="restart_sitl", why=why)
        assert self.rig is not None
        await self.rig.stop()
        self.rig = await Rig.start(
            seed=self.opts.seed,
            size=self.opts.size,
            fps=self.opts.fps,
            out=self.opts.out,
            gcslog=self.gcslog,
        )
        self.targets.link = self.rig.proxy.faults
        await _heard(self.rig)

    async def _land(self, view: VehicleView) -> None:
        assert self.rig is not None
        self.say(f"reset: landing ({view.text()})")
        self.soaklog.write("reset", action="land", mode=view.mode, armed=view.armed)
        ap = open_autopilot("mavlink", self.rig.app_url)
        try:
            await ap.connect(timeout_s=15.0)
            await ap.wait_ready(timeout_s=15.0)
            t = ap.telemetry()
            if t.armed or t.in_air:
                await ap.land(timeout_s=RESET_TIMEOUT_S, wait=True)
        except (AutopilotError, TimeoutError) as e:
            self.say(f"reset: landing failed: {type(e).__name__}: {e}")
            self.soaklog.write("reset", action="land_failed", error=str(e))
        finally:
            await ap.close()


async def _heard(rig: Rig) -> None:
    """Until the ground station has heard the simulator (or ``FIRST_HEARTBEAT_S``)."""
    await _poll(
        lambda: rig.gcs.view.wall_s > 0 and rig.gcs.view.landed_state != 0, FIRST_HEARTBEAT_S
    )


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


async def _poll(cond: Callable[[], bool], timeout_s: float, period_s: float = 0.1) -> bool:
    """True as soon as ``cond()`` holds, False after ``timeout_s`` (wall)."""
    end = time.monotonic() + timeout_s
    while True:
        if cond():
            return True
        if time.monotonic() >= end:
            return False
        await asyncio.sleep(period_s)
