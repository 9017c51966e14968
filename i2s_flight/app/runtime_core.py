"""The one runtime core under every robot: a governed fixed-rate command stream, a watchdog,
the fault scope and one asyncio TaskGroup around the mission.

A robot is an adapter on this core (:class:`RuntimeCore`'s subclasses):

- the drone (:class:`~i2s_flight.app.runtime.FlightRuntime`): ``govern`` -> one setpoint
  through the autopilot, on the clock the app handed the autopilot (``Autopilot.clock``:
  the wall, a paced lockstep SITL or its frames; :mod:`i2s_flight.app.drone_timing`);
- the arm (:class:`~i2s_flight.app.arm_runtime.ArmRuntime`): ``govern_twist`` -> one twist
  on the agent's Zenoh link.

The core owns what both do the same way: the stream's absolute schedule (no drift; after
a stall it resumes instead of bursting), a command's freshness, which commands survive a
stale camera (:func:`~i2s_flight.command_source.is_stop`), the camera's staleness on the
wall or the sim clock with a wall backstop, the link-lost fault that ends the run, the
fault flags and their "back" events, and :meth:`RuntimeCore.run`. The adapter says how to
send, what its link's age is and what else it watches (:meth:`RuntimeCore._watch`).
"""

from __future__ import annotations

import asyncio
import logging
import math
import sys
from abc import ABC, abstractmethod
from collections.abc import Awaitable, Callable, Coroutine
from dataclasses import dataclass, field
from typing import Any, Generic, TypeVar

from i2s_flight.app.fault_scope import FaultScope, LinkLost
from i2s_flight.app.flightlog import FlightLog
from i2s_flight.camera.base import Camera
from i2s_flight.command_source import is_stop
from i2s_flight.types import Frame

if sys.version_info >= (3, 11):
    from asyncio import TaskGroup
else:  # pragma: no cover - exercised on 3.10 only
    from exceptiongroup import BaseExceptionGroup
    from taskgroup import TaskGroup

log = logging.getLogger(__name__)
T = TypeVar("T")
C = TypeVar("C")  # the robot's command
R = TypeVar("R", bound="RuntimeCore[Any]")


@dataclass(frozen=True)
class StreamConfig:
    """What every robot's runtime is configured with (each robot's config extends it)."""

    camera_stale_s: float = 0.5
    # "wall": frame age on the wall clock. "sim": on the robot's clock, for lockstep
    # simulators: they advance only as frames are acknowledged, so a starved CPU stalls
    # the camera and the robot together and the wall clock would cry wolf; a camera that
    # stops while the simulation runs on still ages in sim time. A wall backstop catches a
    # simulator that froze altogether.
    camera_stale_clock: str = "wall"
    camera_stale_backstop_s: float = 10.0
    command_max_age_s: float = 0.5  # a command not refreshed for this long is replaced by hold
    watchdog_period_s: float = 0.05
    telemetry_log_period_s: float = 0.2  # telemetry lines in the flight log (wall)

    def _check(self, rate_name: str, max_hz: float, positive: tuple[str, ...]) -> None:
        """Clear errors for bad values: the rate in 1..``max_hz``, the rest > 0."""
        name = type(self).__name__
        rate = getattr(self, rate_name)
        if not 1.0 <= rate <= max_hz:
            raise ValueError(f"{name}.{rate_name}: expected 1..{max_hz:g} Hz, got {rate}")
        if self.camera_stale_clock not in ("wall", "sim"):
            raise ValueError(
                f"{name}.camera_stale_clock: expected wall or sim, got {self.camera_stale_clock!r}"
            )
        common = (
            "camera_stale_s",
            "camera_stale_backstop_s",
            "command_max_age_s",
            "watchdog_period_s",
            "telemetry_log_period_s",
        )
        for f in (*common, *positive):
            v = getattr(self, f)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name}.{f}: must be > 0, got {v}")


@dataclass
class StreamStats:
    sent: int = 0
    intervals_s: list[float] = field(default_factory=list)
    clipped: int = 0
    holds: int = 0

    def count(self, clipped: bool, fresh: bool) -> None:
        self.sent += 1
        self.clipped += bool(clipped)
        self.holds += not fresh


class RuntimeCore(FaultScope, ABC, Generic[C]):
    """The core; a robot's adapter calls :meth:`_init_core` and fills in the hooks."""

    config: StreamConfig
    camera: Camera | None
    stream_name = "command-stream"  # the stream task's name
    camera_what = "frame"  # what the camera's frames are called in fault texts
    camera_name = "camera"  # and the camera, in the event when it is back

    def _init_core(
        self,
        camera: Camera | None,
        flightlog: FlightLog | None,
        rate_hz: float,
        wall: Callable[[], float],
        keep_intervals: bool = False,
    ) -> None:
        self.camera = camera
        self.log = flightlog
        self._wall = wall
        self._period_s = 1.0 / rate_hz
        self._keep_intervals = keep_intervals
        self._cmd: C | None = None
        self._cmd_t = -math.inf  # when the command was set, on the age clock (_age_now)
        self._init_fault_scope()
        self.camera_fault = False
        self.link_lost = False
        self.stream = StreamStats()
        self._stopping = False  # run() is ending: the pumps return

    # --- the adapter's part ---------------------------------------------------------------
    @abstractmethod
    def now(self) -> float:
        """The robot's time (sim time in a simulator)."""

    @property
    @abstractmethod
    def engaged(self) -> bool:
        """Commands reach the robot (the drone in offboard, the arm's stream started)."""

    @property
    @abstractmethod
    def latest_frame(self) -> Frame | None: ...

    @abstractmethod
    async def _send_one(self, dt_s: float) -> None:
        """Govern the newest command (:meth:`_fresh_command`) and send it to the robot."""

    @abstractmethod
    async def _watch(self) -> None:
        """The watchdog's round for this robot: :meth:`_check_link`, its own state,
        :meth:`_watch_camera`."""

    @abstractmethod
    def _log_telemetry(self, flightlog: FlightLog) -> None: ...

    def _sim_now(self) -> float | None:
        """The robot's time for a sim-clock judgement; None while it has none."""
        return self.now()

    def _age_now(self) -> float:
        """The clock a command's age counts on (the wall unless the adapter says)."""
        return self._wall()

    def _streams_on_wall(self) -> bool:
        return True  # a frame clock sends one setpoint per frame instead

    def _on_link_lost(self) -> None: ...

    def _pump(self) -> Coroutine[Any, Any, None] | None:
        """The camera pump task's coroutine, None without a camera."""
        return None

    def _before_run(self) -> None: ...

    def _mission_started(self, mission: asyncio.Task[None]) -> None: ...

    def _mission_ending(self) -> None: ...

    # --- commands ---------------------------------------------------------------------------
    def _set_command(self, cmd: C) -> None:
        self._cmd = cmd
        self._cmd_t = self._age_now()

    def _fresh_command(self) -> C | None:
        """The newest command unless it aged out (then the adapter sends a hold)."""
        if self._cmd is None or self._age_now() - self._cmd_t > self.config.command_max_age_s:
            return None
        return self._cmd

    def _held_for_staleness(self, source: str, stale: bool) -> bool:
        """Must a command from ``source`` become a hold? On a stale camera (or state),
        unless it is a deliberate stop already."""
        return stale and not is_stop(source)

    # --- the stream ---------------------------------------------------------------------------
    async def _command_stream(self) -> None:
        if not self._streams_on_wall():
            return
        period = self._period_s
        next_wall = self._wall() + period
        last_wall: float | None = None
        while True:
            delay = next_wall - self._wall()
            if delay > 0:
                await asyncio.sleep(delay)
            now_wall = self._wall()
            # Absolute schedule: no drift; after a stall, resume instead of bursting.
            next_wall += period
            if next_wall < now_wall:
                next_wall = now_wall + period
            if not self.engaged or self.link_lost:
                last_wall = None
                continue
            await self._send_one(period if last_wall is None else now_wall - last_wall)
            if last_wall is not None and self._keep_intervals:
                self.stream.intervals_s.append(now_wall - last_wall)
            last_wall = now_wall

    # --- the watchdog -------------------------------------------------------------------------
    async def _watchdog(self) -> None:
        cfg = self.config
        next_log = self._wall()
        while True:
            await asyncio.sleep(cfg.watchdog_period_s)
            if self.log is not None and self._wall() >= next_log:
                next_log = self._wall() + cfg.telemetry_log_period_s
                self._log_telemetry(self.log)
            await self._watch()

    def _check_link(self, age_s: float, limit_s: float, what: str) -> None:
        """No ``what`` for longer than ``limit_s``: nothing more is sent; :class:`LinkLost`
        aborts the mission and ends the run."""
        if age_s > limit_s and not self.link_lost:
            self.link_lost = True
            self._on_link_lost()
            f = LinkLost("link_lost", f"no {what} for {age_s:.2f} s (limit {limit_s} s)")
            self.faults.append(f)
            if self.log is not None:
                self.log.fault(str(f))
            self.abort(str(f))
            raise f

    def _flag(
        self, flagged: bool, stale: bool, why: str, kind: str, what: str, hold: bool = True
    ) -> bool:
        """A fault flag's next value: raised (a fault, and a hold) while engaged, lowered
        (an event, "``what`` back") when the cause is gone."""
        if stale and not flagged and self.engaged:
            if hold:
                self.hold(kind)
            self.fault(kind, why)
            return True
        if not stale and flagged:
            self._event(f"{what} back")
            return False
        return flagged

    async def _watch_camera(self) -> bool:
        """Flag the camera's staleness; True when it has just become stale."""
        if self.camera is None:
            return False
        stale, why = self.camera_stale()
        was = self.camera_fault
        self.camera_fault = self._flag(was, stale, why, "camera_stale", self.camera_name)
        return self.camera_fault and not was

    def camera_stale(self) -> tuple[bool, str]:
        """(stale?, why) on the configured clock (``camera_stale_clock``)."""
        assert self.camera is not None
        cfg = self.config
        what = self.camera_what
        wall_age = self.camera.age_s()
        sim_age = self._camera_sim_age_s()
        if sim_age is None:
            return wall_age > cfg.camera_stale_s, (
                f"no {what} for {wall_age:.2f} s (limit {cfg.camera_stale_s} s)"
            )
        if wall_age > cfg.camera_stale_backstop_s:
            return True, (
                f"no {what} for {wall_age:.2f} s of wall time "
                f"(backstop {cfg.camera_stale_backstop_s} s)"
            )
        return sim_age > cfg.camera_stale_s, (
            f"no {what} for {sim_age:.2f} s of sim time (limit {cfg.camera_stale_s} s)"
        )

    def _camera_sim_age_s(self) -> float | None:
        """The newest frame's age in sim time; None: judge on the wall."""
        frame = self.latest_frame
        t = self._sim_now()
        if self.config.camera_stale_clock != "sim" or frame is None or t is None:
            return None
        return t - frame.stamp_s

    # --- the run ------------------------------------------------------------------------------
    async def run(self: R, main: Callable[[R], Awaitable[T]]) -> T:
        """Run ``main(self)`` with the stream, the watchdog and the camera pump beside it."""
        result: list[T] = []
        tasks: list[asyncio.Task[None]] = []

        async def body() -> None:
            try:
                result.append(await main(self))
            finally:
                self._mission_ending()
                self._stopping = True
                for task in tasks:
                    task.cancel()

        self._before_run()
        try:
            async with TaskGroup() as tg:
                tasks.append(tg.create_task(self._command_stream(), name=self.stream_name))
                tasks.append(tg.create_task(self._watchdog(), name="watchdog"))
                pump = self._pump()
                if pump is not None:
                    tasks.append(tg.create_task(pump, name="camera-pump"))
                self._mission_started(tg.create_task(body(), name="mission"))
        except BaseExceptionGroup as group:
            # Surface the first real error (LinkLost from the watchdog, or the mission's own).
            raise first_error(group) from None
        return result[0]

    def _event(self, message: str) -> None:
        if self.log is not None:
            self.log.event(message)
        log.info("%s", message)


def first_error(group: BaseExceptionGroup) -> BaseException:
    """The first exception in a TaskGroup's group (nested groups searched depth first)
    that is not a cancellation: the cause a runtime re-raises; the group if none."""
    for exc in group.exceptions:
        if isinstance(exc, BaseExceptionGroup):
            return first_error(exc)
        if not isinstance(exc, asyncio.CancelledError):
            return exc
    return group
