"""Simulation time and pacing: real time (with a speed factor) or lockstep.

Real time: sim time tracks the wall clock times ``speed``.
Lockstep: the simulation runs as fast as the CPU allows and, after each camera
frame, waits for the controller to acknowledge that frame (up to a wall-clock
timeout, so it never deadlocks). While no controller acknowledges, it falls back
to real-time pacing so wall-clock clients (ground stations, MAVSDK) still see a
sensible vehicle.
Deterministic lockstep (``strict``): every frame waits for its acknowledgement from the
very first one, with a long wall-clock backstop instead of a fallback to real time, so
sim time moves only when the controller says so and a seed flies the same flight.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable


class RealtimePacer:
    """Sleeps so that ``t_sim_s / speed`` keeps up with, but never runs ahead of, the wall."""

    def __init__(self, speed: float = 1.0, wall: Callable[[], float] = time.monotonic) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed}")
        self.speed = speed
        self._wall = wall
        self._wall0 = wall()
        self._sim0 = 0.0

    def rebase(self, t_sim_s: float) -> None:
        """Restart pacing from now (after a lockstep stretch, do not try to catch up)."""
        self._wall0 = self._wall()
        self._sim0 = t_sim_s

    def pace(self, t_sim_s: float) -> None:
        ahead_s = (t_sim_s - self._sim0) / self.speed - (self._wall() - self._wall0)
        if ahead_s > 0.0:
            time.sleep(ahead_s)
        elif ahead_s < -0.25:
            # Far behind (a slow render, a stall): drop the debt instead of racing.
            self.rebase(t_sim_s)


class LockstepGate:
    """Frame acknowledgements from the controller, fed from a transport thread."""

    def __init__(
        self, timeout_s: float = 1.0, attach_window_s: float = 2.0, strict: bool = False
    ) -> None:
        if not timeout_s > 0:
            raise ValueError(f"lockstep timeout must be > 0, got {timeout_s}")
        self.timeout_s = timeout_s
        self.attach_window_s = attach_window_s
        self.strict = strict
        self._cond = threading.Condition()
        self._acked = -1
        self._last_ack_wall = -float("inf")
        self.timeouts = 0

    def ack(self, frame_index: int) -> None:
        with self._cond:
            if frame_index > self._acked:
                self._acked = frame_index
            self._last_ack_wall = time.monotonic()
            self._cond.notify_all()

    @property
    def attached(self) -> bool:
        """A controller acknowledged recently (always, when strict): lockstep applies."""
        return self.strict or time.monotonic() - self._last_ack_wall < self.attach_window_s

    @property
    def acked(self) -> int:
        """The highest frame index acknowledged so far (-1: none yet)."""
        return self._acked

    def wait(
        self, frame_index: int, idle: Callable[[], None] | None = None, idle_period_s: float = 0.05
    ) -> bool:
        """Block until ``frame_index`` is acknowledged; False on timeout.

        ``idle`` runs every ``idle_period_s`` while waiting: the simulator keeps its
        wall-clock duties (HEARTBEAT, answering commands) while sim time stands still.
        Commands it answers there take effect at the frozen sim time, as they would at
        the next tick's start: both come before the next physics step.
        """
        deadline = time.monotonic() + self.timeout_s
        while True:
            with self._cond:
                if self._acked >= frame_index:
                    return True
                left = deadline - time.monotonic()
                if left <= 0:
                    self.timeouts += 1
                    return False
                self._cond.wait(min(left, idle_period_s))
                if self._acked >= frame_index:
                    return True
            if idle is not None:
                idle()
