"""The clocks the app's waits run on: the wall, a paced lockstep simulator, or its frames.

Every wait that needs the vehicle to move on (a skill's refresh tick, a sleep, waiting for
a state in the autopilot) goes through a clock. The app builds one clock for a flight and
hands it to the autopilot at construction (``Autopilot.clock``); the runtime reads it
there, so the autopilot's waits and the runtime's timing can never disagree:

- :class:`WallClock`: ``asyncio.sleep``; what a real vehicle needs.
- :class:`LockstepClock`: the wall too, against a lockstep simulator whose frames the
  runtime acknowledges no faster than the wall clock (*paced*): the autopilot's sim-time
  timers (offboard loss: 1 s) then see the wall-clock setpoint stream at its real rate.
- :class:`FrameClock` (in a flight, inside a :class:`DeterministicClock`, which runs on the
  wall until the runtime's pump drives it): time moves only when the runtime's camera pump *advances* it to a
  frame's stamp. A waiting task *parks*; the pump wakes every parked task, waits until
  each has parked again (or finished), then sends the setpoint and acknowledges the
  frame, and only then does the simulator step on. Every decision is therefore taken at
  a frame, on the state at that frame, however fast or loaded the machine is.

Wall-clock limits remain only as backstops against a dead peer (:class:`ClockStalled`).
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from typing import Protocol

log = logging.getLogger(__name__)


class ClockStalled(TimeoutError):
    """A frame clock did not move for its backstop (the simulator or the pump is gone)."""


class Repeating(Protocol):
    def cancel(self) -> object: ...


class TickClock(Protocol):
    """What waits run on. ``frame_driven``: time moves only on frames (deterministic).
    ``paced``: a lockstep simulator's frames are acknowledged no faster than the wall."""

    @property
    def frame_driven(self) -> bool: ...

    paced: bool

    def now_s(self) -> float: ...

    async def tick(self, period_s: float) -> None:
        """Let the world move on for about ``period_s`` (one frame when frame-driven)."""
        ...

    async def sleep(self, duration_s: float) -> None: ...

    def repeat(self, callback: Callable[[], None], period_s: float) -> Repeating:
        """Call ``callback`` every ``period_s`` (every frame when frame-driven) until cancelled."""
        ...


class WallClock:
    frame_driven = False
    paced = False

    def now_s(self) -> float:
        return time.monotonic()

    async def tick(self, period_s: float) -> None:
        await asyncio.sleep(period_s)

    async def sleep(self, duration_s: float) -> None:
        await asyncio.sleep(duration_s)

    def repeat(self, callback: Callable[[], None], period_s: float) -> Repeating:
        async def loop() -> None:
            while True:
                callback()
                await asyncio.sleep(period_s)

        # The caller owns it (cancels and awaits it): see Clock.repeat.
        return asyncio.create_task(loop(), name="wall-clock-repeat")


class LockstepClock(WallClock):
    """The wall clock, for a lockstep simulator paced to it (module docstring)."""

    paced = True


class _Callback:
    def __init__(self, clock: FrameClock, callback: Callable[[], None]) -> None:
        self._clock, self.callback = clock, callback

    def cancel(self) -> None:
        if self in self._clock._callbacks:
            self._clock._callbacks.remove(self)


class FrameClock:
    """Sim time, moved by :meth:`advance` once per frame (see the module docstring).

    ``stall_s``: a parked task that sees no frame for this long (wall) raises
    :class:`ClockStalled`. ``settle_s``: the longest :meth:`advance` waits for the woken
    tasks to park again (a subgoal being imagined counts: imagining takes no sim time);
    past it the frame is acknowledged anyway and counted in :attr:`unsettled`.
    """

    frame_driven = True
    paced = False  # the frames are the clock: each one is acknowledged once decided

    def __init__(self, stall_s: float = 120.0, settle_s: float = 120.0) -> None:
        if not (stall_s > 0 and settle_s > 0):
            raise ValueError(
                f"FrameClock: stall_s and settle_s must be > 0, got {stall_s}, {settle_s}"
            )
        self.stall_s, self.settle_s = stall_s, settle_s
        self._t_s = math.nan
        self._generation = 0
        self._next: asyncio.Future[None] | None = None
        self._parked: dict[asyncio.Task[object], int] = {}  # task -> generation it parked at
        self._parents: dict[asyncio.Task[object], asyncio.Task[object]] = {}  # delegations
        self._settled = asyncio.Event()
        self._callbacks: list[_Callback] = []
        self.ticks = 0
        self.unsettled = 0  # frames acknowledged before every task had parked again

    def now_s(self) -> float:
        return self._t_s

    # --- the waiting side --------------------------------------------------------------
    def join(self, task: asyncio.Task[object]) -> None:
        """Count ``task`` as busy from now until it parks: a mission must be joined before
        the first frame, or the pump would step past what it does before its first wait."""
        if task not in self._parked:
            task.add_done_callback(self._on_done)
        self._parked[task] = -1
        self._settled.clear()

    def delegate(self, child: asyncio.Task[object]) -> None:
        """The calling task now waits for ``child`` (a skill run as its own task): the child
        takes its part until it ends, then the caller is busy again. Without this the pump
        would see the caller as busy for ever, or no one at all between two children."""
        parent = asyncio.current_task()
        if parent is not None and parent in self._parked:
            del self._parked[parent]
            self._parents[child] = parent
        self.join(child)

    def _on_done(self, task: asyncio.Task[object]) -> None:
        # One callback, in this order: the parent is busy again before anyone checks.
        self._parked.pop(task, None)
        parent = self._parents.pop(task, None)
        if parent is not None and not parent.done():
            self.join(parent)
        self._check_settled()

    async def park(self) -> None:
        """Wait for the next frame (the caller's part of this frame is done)."""
        task = asyncio.current_task()
        if self._next is None or self._next.done():
            self._next = asyncio.get_running_loop().create_future()
        nxt = self._next
        if task is not None:
            if task not in self._parked:
                self.join(task)
            self._parked[task] = self._generation
        self._check_settled()
        try:
            await asyncio.wait_for(asyncio.shield(nxt), self.stall_s)
        except TimeoutError:
            raise ClockStalled(
                f"frame clock: no frame for {self.stall_s:.0f} s of wall time "
                f"(last at {self._t_s:.3f} s sim); is the simulator running?"
            ) from None

    async def tick(self, period_s: float) -> None:
        await self.park()

    async def sleep(self, duration_s: float) -> None:
        end = self._t_s + duration_s
        await self.park()
        while not self._t_s >= end - 1e-9:  # also parks while the time is still unknown
            await self.park()

    def repeat(self, callback: Callable[[], None], period_s: float) -> Repeating:
        handle = _Callback(self, callback)
        self._callbacks.append(handle)
        return handle

    # --- the pump's side ---------------------------------------------------------------
    async def advance(self, t_s: float) -> None:
        """Move time to ``t_s``, wake every parked task, wait until each has parked again
        or finished, then run the per-frame callbacks."""
        self._t_s = float(t_s)
        self._generation += 1
        self.ticks += 1
        self._settled.clear()
        if self._next is not None and not self._next.done():
            self._next.set_result(None)
        self._next = None
        self._check_settled()
        try:
            await asyncio.wait_for(self._settled.wait(), self.settle_s)
        except TimeoutError:
            self.unsettled += 1
            log.warning(
                "frame clock: tasks still busy %.0f s after the frame at %.3f s: %s; "
                "acknowledging it anyway (this flight is no longer reproducible)",
                self.settle_s,
                self._t_s,
                ", ".join(t.get_name() for t in self._busy()),
            )
        for handle in list(self._callbacks):
            handle.callback()

    def _busy(self) -> list[asyncio.Task[object]]:
        # A task that ended leaves in its done callback (which may hand back to a parent).
        return [t for t, g in self._parked.items() if g != self._generation]

    def _check_settled(self) -> None:
        if not self._busy():
            self._settled.set()

    def leave(self) -> None:
        """The calling task takes no more part (it is about to end or to stop waiting on
        this clock): the pump no longer waits for it."""
        task = asyncio.current_task()
        if task is not None:
            self._parked.pop(task, None)
            self._parents.pop(task, None)
        self._check_settled()


class DeterministicClock:
    """The clock of a deterministic flight, handed to the autopilot at construction: the
    wall until a runtime drives it by frames (:meth:`drive`: connecting and waiting for the
    estimator come before the camera pump moves time), the :class:`FrameClock` while it
    does, the wall again once it lets go (:meth:`release`)."""

    paced = False

    def __init__(self, frames: FrameClock) -> None:
        self.frames = frames
        self._wall = WallClock()
        self._now: TickClock = self._wall

    @property
    def frame_driven(self) -> bool:
        return self._now.frame_driven

    def drive(self) -> None:
        """A runtime's camera pump moves time from now on (it advances :attr:`frames`)."""
        self._now = self.frames

    def release(self) -> None:
        self._now = self._wall

    def now_s(self) -> float:
        return self._now.now_s()

    async def tick(self, period_s: float) -> None:
        await self._now.tick(period_s)

    async def sleep(self, duration_s: float) -> None:
        await self._now.sleep(duration_s)

    def repeat(self, callback: Callable[[], None], period_s: float) -> Repeating:
        return self._now.repeat(callback, period_s)
