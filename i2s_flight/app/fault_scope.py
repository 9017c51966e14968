"""Faults and aborts, shared by the robot runtimes (the drone's and the arm's).

A skill runs inside :meth:`FaultScope.abortable`; an abort (SIGINT, a watchdog) holds the
robot and cancels the skill; :meth:`FaultScope.fault` records what went wrong in the
flight log. The runtime provides ``hold(source)``, ``_event(message)`` and ``log``.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Coroutine
from typing import TYPE_CHECKING, Any, TypeVar

if TYPE_CHECKING:
    from i2s_flight.app.flightlog import FlightLog

log = logging.getLogger(__name__)
T = TypeVar("T")


class FlightFault(RuntimeError):
    """A fault that ends the current skill: the runner holds, then lands."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.detail = detail


class LinkLost(FlightFault):
    """No autopilot heartbeat for longer than ``heartbeat_lost_s``: nothing more is sent."""


class Aborted(FlightFault):
    """The operator (SIGINT) or a watchdog asked to abort the mission."""


class FaultScope:
    """Abort and fault bookkeeping; call :meth:`_init_fault_scope` in ``__init__``."""

    log: FlightLog | None

    def _init_fault_scope(self) -> None:
        self.faults: list[FlightFault] = []
        self._abort = asyncio.Event()
        self.abort_reason = ""

    def hold(self, source: str = "hold") -> None:
        raise NotImplementedError

    def _event(self, message: str) -> None:
        raise NotImplementedError

    def check(self) -> None:
        """Raise the pending abort, if any (skills call this in their loops)."""
        if self._abort.is_set():
            raise Aborted("abort", self.abort_reason)

    def abort(self, reason: str) -> None:
        if not self._abort.is_set():
            self.abort_reason = reason
            self._abort.set()
            self.hold("abort")
            self._event(f"abort: {reason}")

    def clear_abort(self) -> None:
        self._abort.clear()

    async def abortable(self, coro: Coroutine[Any, Any, T]) -> T:
        """Run ``coro`` until it finishes or an abort arrives (then it is cancelled).

        Both tasks are owned here: neither outlives the call, whatever way it ends (the
        skill's result, an abort, an outer cancel), and the skill's exception is raised."""
        self.check()
        task = asyncio.create_task(coro, name="skill")
        # Whatever way this ends (abort, outer cancel), the skill's exception is retrieved.
        task.add_done_callback(_retrieve)
        self._adopt(task)
        waiter = asyncio.create_task(self._abort.wait(), name="abort-waiter")
        try:
            done, _ = await asyncio.wait({task, waiter}, return_when=asyncio.FIRST_COMPLETED)
            if task in done:
                return task.result()
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
            raise Aborted("abort", self.abort_reason)
        finally:
            waiter.cancel()
            if not task.done():
                task.cancel()
            await asyncio.gather(waiter, task, return_exceptions=True)

    def _adopt(self, task: asyncio.Task[Any]) -> None:
        """The calling task now waits for ``task`` (a skill run by :meth:`abortable`); a
        runtime whose time moves by frames hands the caller's part to it."""

    def fault(self, kind: str, detail: str) -> FlightFault:
        f = FlightFault(kind, detail)
        self.faults.append(f)
        if self.log is not None:
            self.log.fault(f"{kind}: {detail}")
        log.warning("fault %s: %s", kind, detail)
        return f


def _retrieve(task: asyncio.Future[Any]) -> None:
    if not task.cancelled() and task.exception() is not None:
        log.debug("skill ended with %r", task.exception())
