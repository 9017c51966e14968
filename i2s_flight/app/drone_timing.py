"""The drone runtime's timing: one strategy object per clock the app hands the autopilot.

The flight's clock is the autopilot's (``Autopilot.clock``, given at construction); the
runtime asks it once (:func:`timing_for`) and from then on its time, its skills' waits,
its frames and their acknowledgements go through the strategy:

- :class:`WallTiming` (a ``WallClock``: a real vehicle, a free-running SITL): the wall
  clock; the setpoint stream runs on it; a skill acknowledges each frame it read at once.
  Frames no skill reads from a lockstep camera are acknowledged at real time
  (:class:`~i2s_flight.app.ack_pacer.AckPacer`).
- :class:`PacedTiming` (a ``LockstepClock``): as the wall, and the frames a skill reads
  are acknowledged no faster than the wall clock either. The setpoint stream and the
  watchdog run on the wall while the autopilot's timers (offboard loss: 1 s) run on sim
  time; a servo faster than real time let the sim run 4-15x, a few setpoints per
  simulated second, and lossy links then tripped the offboard-loss failsafe (the soak).
- :class:`FrameTiming` (a ``DeterministicClock``, a deterministic lockstep SITL only): the
  whole flight (from the mission's start to its end) runs on the simulator's frames (:mod:`i2s_flight.frame_clock`). For each frame the
  camera pump waits until the autopilot's telemetry has reached the frame's stamp, wakes
  every waiting skill, lets each take its decision and wait again, sends the one governed
  setpoint for that frame, and only then acknowledges the frame. The wall-clock stream
  stays idle; command, camera and position age count in sim time, with wall-clock
  backstops. The same seed then flies the same flight on any machine.
"""

from __future__ import annotations

import asyncio
import logging
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from i2s_flight.camera.base import Camera, CameraTimeout
from i2s_flight.frame_clock import DeterministicClock, TickClock
from i2s_flight.robot.frame_feed import pump_frames
from i2s_flight.types import Frame

if TYPE_CHECKING:
    from i2s_flight.app.runtime import FlightRuntime

log = logging.getLogger(__name__)


class WallTiming:
    """A ``WallClock``'s timing (module docstring)."""

    streams_on_wall = True
    frame_clocked = False

    def __init__(self, rt: FlightRuntime) -> None:
        self.rt = rt

    # --- time -------------------------------------------------------------------------
    def frame_s(self) -> float:
        """The current frame's stamp; NaN: the autopilot's telemetry tells the time."""
        return math.nan

    def age_now(self) -> float:
        """What a command's age counts on."""
        return self.rt._wall()

    async def tick(self, period_s: float) -> None:
        await asyncio.sleep(period_s)

    def adopt(self, task: asyncio.Task[Any]) -> None:
        """The calling task now waits for ``task`` (a skill)."""

    def join(self, mission: asyncio.Task[None]) -> None:
        """The mission starts."""

    def leave(self) -> None:
        """The mission ends."""

    # --- staleness ---------------------------------------------------------------------
    def camera_too_old(self) -> bool:
        """The stream's own check of the camera's age (the hold must not wait for the
        watchdog)."""
        cam = self.rt.camera
        return cam is not None and cam.age_s() > self.rt.config.camera_stale_s

    def camera_sim_age_s(self, configured: Callable[[], float | None]) -> float | None:
        return configured()  # the configured clock (camera_stale_clock)

    def position_on_sim(self) -> bool:
        return self.rt.config.camera_stale_clock == "sim"

    # --- frames ------------------------------------------------------------------------
    async def next_frame(self, after_index: int, timeout_s: float | None) -> Frame:
        rt = self.rt
        sim_clock = rt.config.camera_stale_clock == "sim"
        if timeout_s is None:
            timeout_s = rt.config.camera_stale_backstop_s if sim_clock else rt.config.camera_stale_s
        timeout = timeout_s

        def ready() -> bool:
            f = rt._frame
            fresh = f is not None and f.index > after_index and not rt.camera_fault
            # On the sim clock the wall wait is only a backstop: the watchdog's fault ends it.
            return fresh or (sim_clock and rt.camera_fault)

        async with rt._frame_cond:
            try:
                await asyncio.wait_for(rt._frame_cond.wait_for(ready), timeout)
            except TimeoutError:
                raise CameraTimeout(
                    f"no new frame after index {after_index} within {timeout:.2f} s"
                ) from None
            if rt.camera_fault:
                raise CameraTimeout(
                    f"no new frame after index {after_index}: camera stale on the sim clock"
                )
            assert rt._frame is not None
            return rt._frame

    def frame_done(self, camera: Camera, frame: Frame) -> None:
        """A skill is done with ``frame``."""
        camera.done(frame)

    def _ack_delay_s(self, frame: Frame) -> float:
        """How long to hold back the acknowledgement of ``frame``: a lockstep camera's until
        the wall clock has caught up with its stamp (:class:`AckPacer`), else none."""
        if not getattr(self.rt.camera, "lockstep", False):
            return 0.0
        return self.rt._ack_pacer.delay_s(frame.stamp_s, self.rt._wall())

    async def on_frame(self, camera: Camera, frame: Frame) -> None:
        """The pump's step: the newest frame for the skills; acknowledged here when no
        skill consumes frames."""
        await _set_frame(self.rt, frame)
        if self.rt._consumers == 0:
            delay_s = self._ack_delay_s(frame)
            if delay_s > 0.0:
                await asyncio.sleep(delay_s)
            camera.done(frame)


class PacedTiming(WallTiming):
    """A ``LockstepClock``'s timing: a skill's frames too are acknowledged at real time."""

    def frame_done(self, camera: Camera, frame: Frame) -> None:
        """Acknowledge ``frame`` after the pacer's delay; the skill goes on at once (in
        lockstep the next frame only comes after the acknowledgement)."""
        delay_s = self._ack_delay_s(frame)
        if delay_s > 0.0:
            asyncio.get_running_loop().call_later(delay_s, camera.done, frame)
        else:
            camera.done(frame)


class FrameTiming(WallTiming):
    """A ``FrameClock``'s timing (module docstring)."""

    streams_on_wall = False  # the frame pump sends one setpoint per frame
    frame_clocked = True

    def __init__(self, rt: FlightRuntime, clock: DeterministicClock) -> None:
        if rt.camera is None or not getattr(rt.camera, "lockstep", False):
            raise ValueError(
                "a frame clock (--deterministic) needs a lockstep camera (the frames are the "
                f"clock), got {type(rt.camera).__name__ if rt.camera else None}"
            )
        super().__init__(rt)
        self.clock = clock
        self.frames = clock.frames

    def frame_s(self) -> float:
        return self.frames.now_s()

    def age_now(self) -> float:
        return self.rt.now()

    async def tick(self, period_s: float) -> None:
        await self.frames.park()

    def adopt(self, task: asyncio.Task[Any]) -> None:
        self.frames.delegate(task)

    def join(self, mission: asyncio.Task[None]) -> None:
        self.clock.drive()  # the autopilot's waits too: from now on the pump moves time
        self.frames.join(mission)  # before the pump's first frame

    def leave(self) -> None:
        self.frames.leave()
        self.clock.release()  # closing waits on the wall again

    def camera_too_old(self) -> bool:
        return False  # frames are the clock: only the watchdog's backstop judges

    def camera_sim_age_s(self, configured: Callable[[], float | None]) -> float | None:
        return 0.0  # the newest frame is now: only a frozen simulator (the backstop) is stale

    def position_on_sim(self) -> bool:
        return True

    async def next_frame(self, after_index: int, timeout_s: float | None) -> Frame:
        while True:
            if self.rt.camera_fault:
                raise CameraTimeout(f"no new frame after index {after_index}: camera stale")
            f = self.rt._frame
            if f is not None and f.index > after_index:
                return f
            await self.frames.park()

    def frame_done(self, camera: Camera, frame: Frame) -> None:
        pass  # the pump acknowledges each frame once every skill waits again

    async def on_frame(self, camera: Camera, frame: Frame) -> None:
        """The frame clock's step: telemetry, wake, settle, setpoint, ack."""
        rt = self.rt
        previous = rt._frame
        if previous is not None and frame.index <= previous.index:
            return  # the simulator sent a waiting frame again
        await self._await_telemetry(frame.stamp_s)
        await _set_frame(rt, frame)
        await self.frames.advance(frame.stamp_s)
        if rt.engaged and not rt.link_lost:
            dt_s = frame.stamp_s - previous.stamp_s if previous is not None else 0.0
            await rt._send_one(dt_s if dt_s > 0 else 1.0 / rt.config.setpoint_rate_hz)
        camera.done(frame)

    async def _await_telemetry(self, stamp_s: float) -> None:
        """Until the autopilot's telemetry reaches ``stamp_s`` (the SITL sends the frame's
        state just before the frame; ms stamps, truncated), or a wall backstop."""
        rt = self.rt
        deadline = rt._wall() + rt.config.telemetry_sync_s
        while not rt.autopilot.telemetry().stamp_s >= stamp_s - 0.0015:
            if rt._wall() > deadline:
                rt.telemetry_sync_misses += 1
                if rt.telemetry_sync_misses <= 3:
                    log.warning(
                        "frame clock: no telemetry for the frame at %.3f s within %.1f s "
                        "(last %.3f s); deciding on older telemetry",
                        stamp_s,
                        rt.config.telemetry_sync_s,
                        rt.autopilot.telemetry().stamp_s,
                    )
                return
            await asyncio.sleep(0.0005)


def timing_for(rt: FlightRuntime, clock: TickClock) -> WallTiming:
    """The timing of the autopilot's clock: the one place the runtime asks which it is."""
    if isinstance(clock, DeterministicClock):
        return FrameTiming(rt, clock)
    return PacedTiming(rt) if clock.paced else WallTiming(rt)


async def _set_frame(rt: FlightRuntime, frame: Frame) -> None:
    async with rt._frame_cond:
        rt._frame = frame
        rt._frame_cond.notify_all()


async def camera_pump(rt: FlightRuntime) -> None:
    """The newest frame for the skills, each handed to the timing's step."""
    camera = rt.camera
    assert camera is not None

    async def on_frame(frame: Frame) -> None:
        await rt.timing.on_frame(camera, frame)

    await pump_frames(camera, on_frame, lambda: rt._stopping, rt.fault, rt._event)
