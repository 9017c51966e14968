"""Pacing the acknowledgements of frames that no skill reads, against a lockstep simulator.

In lockstep the simulator steps on as soon as a frame is acknowledged. While no skill
reads frames (takeoff, hold, imagining, forward, land) the runtime acknowledges them
itself. Doing so at once let the simulator run up to 13 times faster than the app's
wall-clock parts (the soak measured it): the 50 Hz setpoint stream then gave the vehicle
a few setpoints per simulated second, and the autopilot's own timers (preflight disarm,
offboard loss) fired in what was a fraction of a second for the app. Holding each
acknowledgement until the wall clock has caught up keeps those phases at real time, as
the simulator runs by itself when no controller acknowledges at all.
"""

from __future__ import annotations


class AckPacer:
    """``delay_s(stamp_s, wall_s)``: how long to wait before acknowledging a frame
    stamped ``stamp_s`` (simulated seconds) at wall time ``wall_s``. Pure bookkeeping."""

    def __init__(self, max_behind_s: float = 0.25, max_ahead_s: float = 1.0) -> None:
        if not (max_behind_s > 0 and max_ahead_s > 0):
            raise ValueError(
                f"AckPacer: max_behind_s and max_ahead_s must be > 0, "
                f"got {max_behind_s} and {max_ahead_s}"
            )
        self.max_behind_s = max_behind_s
        self.max_ahead_s = max_ahead_s
        self._ref: tuple[float, float] | None = None  # (wall_s, stamp_s) pacing starts from

    def reset(self) -> None:
        """A skill took the frames over: the next unread frame starts pacing afresh."""
        self._ref = None

    def delay_s(self, stamp_s: float, wall_s: float) -> float:
        if self._ref is None or stamp_s < self._ref[1]:  # first frame, or the sim was reset
            self._ref = (wall_s, stamp_s)
            return 0.0
        wall0, stamp0 = self._ref
        ahead_s = (stamp_s - stamp0) - (wall_s - wall0)
        if ahead_s < -self.max_behind_s or ahead_s > self.max_ahead_s:
            # Far behind (a slow render, a loaded machine): never race to catch up. Far
            # ahead (a clock jump): never stall the simulator for it.
            self._ref = (wall_s, stamp_s)
            return 0.0
        return max(0.0, ahead_s)
