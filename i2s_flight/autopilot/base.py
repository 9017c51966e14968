"""The Autopilot protocol, its telemetry snapshot, typed errors and the backend registry.

Every backend (``mavlink``: pymavlink, PX4 or ArduPilot dialect; ``mavsdk``: MAVSDK 4.x
native, PX4 or ArduPilot) implements :class:`Autopilot` and passes ``tests/autopilot/test_contract.py``.
The app streams :class:`~i2s_flight.types.BodyVelocityCommand` through
:meth:`Autopilot.send_velocity_body` and never asks which backend it has.

Every wait for the vehicle has a wall-clock timeout and ends in a typed error:
:class:`ConnectionTimeout`, :class:`CommandTimeout`, :class:`CommandDenied`,
:class:`StateTimeout` (the vehicle did not get where it was told), :class:`VehicleStateError`
(it went somewhere else: disarmed mid-takeoff, left the mode) and :class:`ConnectionLost`.
"""

from __future__ import annotations

import logging
import math
import time
from collections import deque
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from i2s_flight.autopilot.statustext import TextChunks
from i2s_flight.frame_clock import TickClock, WallClock
from i2s_flight.registry import Registry
from i2s_flight.types import BodyVelocityCommand

# MAV_LANDED_STATE
LANDED_UNKNOWN, LANDED_ON_GROUND, LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING = 0, 1, 2, 3, 4
IN_AIR_STATES = frozenset({LANDED_IN_AIR, LANDED_TAKEOFF, LANDED_LANDING})

#: MAVSDK's heartbeat timeout: no HEARTBEAT for this long (wall clock) and the link is lost.
LINK_TIMEOUT_S = 3.0
#: ``takeoff`` returns once the autopilot's own climb is over (its landed state has left
#: TAKEOFF, where it reports one: PX4 and ArduCopter both do), the climb has (almost)
#: stopped, so a velocity command right after it does not overshoot, and the height is
#: this close to the target. 0.5 m: a real estimate's altitude wanders (GPS/baro noise;
#: PX4's own altitude acceptance NAV_MC_ALT_RAD is 0.8 m), and 0.2 m assumed a perfect one.
TAKEOFF_TOLERANCE_M = 0.5
TAKEOFF_SETTLED_M_S = 0.3


def at_takeoff_height(t: Telemetry, target_m: float) -> bool:
    """The take-off is done: see :data:`TAKEOFF_TOLERANCE_M`."""
    if t.landed_state in (LANDED_TAKEOFF, LANDED_ON_GROUND):
        return False  # the autopilot is still climbing (or has not left the ground)
    return (
        abs(t.height_m - target_m) <= TAKEOFF_TOLERANCE_M
        and abs(float(t.v_ned_m_s[2])) <= TAKEOFF_SETTLED_M_S
    )


def _nan(n: int) -> np.ndarray:
    return np.full(n, np.nan)


@dataclass(frozen=True, eq=False)  # arrays inside: compare fields, not snapshots
class Telemetry:
    """The latest state of the vehicle; positions NED relative to home, SI units.

    Unknown values are NaN (``stamp_s``, vectors), ``"UNKNOWN"`` (``mode``) or
    ``LANDED_UNKNOWN`` (``landed_state``). Until the autopilot reports a home position,
    ``p_ned_m`` is relative to the autopilot's local origin (the same point on PX4 and
    ArduPilot SITL).
    """

    stamp_s: float = math.nan  # autopilot time (time_boot_ms); sim time on the shim
    p_ned_m: np.ndarray = field(default_factory=lambda: _nan(3))
    v_ned_m_s: np.ndarray = field(default_factory=lambda: _nan(3))
    q_ned_frd: np.ndarray = field(default_factory=lambda: _nan(4))  # (w, x, y, z)
    yaw_rad: float = math.nan
    armed: bool = False
    # The autopilot's own name: PX4 OFFBOARD/HOLD/TAKEOFF/..., ArduPilot GUIDED/LOITER/...
    mode: str = "UNKNOWN"
    offboard: bool = False  # the mode follows our setpoints (PX4 OFFBOARD, ArduPilot GUIDED)
    in_air: bool = False
    landed_state: int = LANDED_UNKNOWN
    heartbeat_age_s: float = math.inf  # wall seconds since the autopilot's last HEARTBEAT
    # The position's own age. HEARTBEATs prove the link, not the estimate: an estimator
    # that stops publishing LOCAL_POSITION_NED while HEARTBEATs go on must still read as
    # stale, or the geofence runs on where the vehicle was.
    position_age_s: float = math.inf  # wall seconds since the last position (LOCAL_POSITION_NED)
    position_stamp_s: float = math.nan  # autopilot time of that position (sim time on the shim)

    @property
    def height_m(self) -> float:
        """Height above home (-down), NaN while unknown."""
        return float(-self.p_ned_m[2])

    def summary(self) -> str:
        p = ", ".join(f"{x:.2f}" for x in self.p_ned_m)
        return (
            f"mode={self.mode} armed={self.armed} landed_state={self.landed_state} "
            f"p_ned_m=({p}) yaw_rad={self.yaw_rad:.2f} heartbeat_age_s={self.heartbeat_age_s:.1f} "
            f"position_age_s={self.position_age_s:.1f}"
        )


# --- errors -----------------------------------------------------------------------------


class AutopilotError(RuntimeError):
    """Base of every error an Autopilot raises about the vehicle or the link."""


class ConnectionTimeout(AutopilotError):
    def __init__(self, url: str, timeout_s: float, detail: str = "") -> None:
        self.url, self.timeout_s = url, timeout_s
        extra = f" ({detail})" if detail else ""
        super().__init__(f"no autopilot HEARTBEAT on {url} within {timeout_s:g} s{extra}")


class ConnectionLost(AutopilotError):
    def __init__(self, heartbeat_age_s: float, what: str) -> None:
        self.heartbeat_age_s = heartbeat_age_s
        super().__init__(
            f"{what}: no HEARTBEAT from the autopilot for {heartbeat_age_s:.1f} s "
            f"(link timeout {LINK_TIMEOUT_S:g} s)"
        )


class NotConnected(AutopilotError):
    def __init__(self, what: str) -> None:
        super().__init__(f"{what}: not connected; call connect() first")


class CommandTimeout(AutopilotError):
    def __init__(self, command: str, attempts: int, timeout_s: float) -> None:
        self.command, self.attempts = command, attempts
        super().__init__(
            f"{command}: no COMMAND_ACK after {attempts} attempt(s) of {timeout_s:g} s each"
        )


class CommandDenied(AutopilotError):
    """The autopilot answered, and the answer was no (``result`` names why)."""

    def __init__(self, command: str, result: str, detail: str = "") -> None:
        self.command, self.result = command, result
        extra = f": {detail}" if detail else ""
        super().__init__(f"{command}: autopilot answered {result}{extra}")


class StateTimeout(AutopilotError):
    """The vehicle did not reach the expected state in time."""

    def __init__(self, what: str, timeout_s: float, last: Telemetry) -> None:
        self.what, self.timeout_s, self.last = what, timeout_s, last
        super().__init__(f"{what}: not reached within {timeout_s:g} s; last: {last.summary()}")


class NotReady(StateTimeout):
    """``wait_ready`` ran out of time; ``reasons`` says what was missing."""

    def __init__(self, reasons: list[str], timeout_s: float, last: Telemetry) -> None:
        self.reasons = reasons
        super().__init__(f"ready ({'; '.join(reasons) or 'unknown'})", timeout_s, last)


class RecentTexts:
    """The autopilot's last few STATUSTEXTs, numbered: what it said since a command was
    sent (PX4 accepts OFFBOARD without setpoints and explains only in a text)."""

    def __init__(self, keep: int = 16) -> None:
        self._texts: deque[str] = deque(maxlen=keep)
        self._chunks = TextChunks()
        self.count = 0

    def add(self, text: str) -> None:
        self._texts.append(text)
        self.count += 1

    def add_message(self, text: str, text_id: int = 0, chunk_seq: int = 0) -> list[str]:
        """One STATUSTEXT message as received: its text, once whole (MAVLink 2 splits texts
        over 50 characters into chunks, :mod:`~i2s_flight.autopilot.statustext`), is kept
        and returned; a chunk that does not end a text returns nothing yet."""
        done = self._chunks.add(text, text_id, chunk_seq)
        for whole in done:
            self.add(whole)
        return done

    def since(self, mark: int) -> list[str]:
        n = min(self.count - mark, len(self._texts))
        return list(self._texts)[len(self._texts) - n :] if n > 0 else []


def said_since(e: StateTimeout, texts: RecentTexts, mark: int) -> StateTimeout:
    """``e`` with what the autopilot said since ``mark`` (itself when it said nothing)."""
    new = texts.since(mark)
    if not new:
        return e
    return StateTimeout(
        f"{e.what} (accepted, but the autopilot said: {'; '.join(new)})", e.timeout_s, e.last
    )


class VehicleStateError(AutopilotError):
    """While waiting for one state the vehicle went into another (e.g. disarmed mid-takeoff)."""

    def __init__(self, what: str, why: str, last: Telemetry) -> None:
        self.what, self.why, self.last = what, why, last
        super().__init__(f"{what}: {why}; last: {last.summary()}")


# --- waiting ----------------------------------------------------------------------------


_WALL = WallClock()


async def wait_for_state(
    telemetry: Callable[[], Telemetry],
    done: Callable[[Telemetry], bool],
    *,
    what: str,
    timeout_s: float,
    fail: Callable[[Telemetry], str | None] | None = None,
    poll_s: float = 0.02,
    clock: TickClock | None = None,
) -> Telemetry:
    """Poll ``telemetry()`` until ``done``; raise on timeout, on ``fail`` or on a lost link.

    ``fail(t)`` returns a reason string when the wait can no longer succeed. ``clock``:
    what the polls and the timeout run on (default the wall); a frame clock polls once per
    frame, after the telemetry of that frame is in, and counts the timeout in sim time.
    """
    clock = clock or _WALL
    if clock.frame_driven:
        await clock.tick(poll_s)  # decide on a frame's state, never mid-frame
    deadline = clock.now_s() + timeout_s
    while True:
        t = telemetry()
        if done(t):
            return t
        if t.heartbeat_age_s > LINK_TIMEOUT_S:
            raise ConnectionLost(t.heartbeat_age_s, what)
        why = fail(t) if fail is not None else None
        if why:
            raise VehicleStateError(what, why, t)
        if clock.now_s() >= deadline:
            raise StateTimeout(what, timeout_s, t)
        await clock.tick(poll_s)


#: While waiting for readiness, what is still missing is logged this often (wall s).
READY_PROGRESS_S = 5.0


def ready_check(
    reasons: Callable[[], list[str]], timeout_s: float, logger: logging.Logger
) -> Callable[[Telemetry], bool]:
    """A ``wait_for_state`` predicate for ``wait_ready`` that says what is missing every
    :data:`READY_PROGRESS_S`: a cold ArduCopter sends no LOCAL_POSITION_NED for about 41 s
    after boot (issue 16 #5), and a silent wait looks like a hang."""
    t0 = time.monotonic()
    next_say = [t0 + READY_PROGRESS_S]

    def ready(_: Telemetry) -> bool:
        missing = reasons()
        now = time.monotonic()
        if missing and now >= next_say[0]:
            next_say[0] = now + READY_PROGRESS_S
            logger.info(
                "autopilot not ready after %d s (waiting up to %g s): %s",
                int(now - t0),
                timeout_s,
                "; ".join(missing),
            )
        return not missing

    return ready


#: Between two ARMs while the autopilot answers "not yet" (pre-arm checks failing).
ARM_RETRY_S = 0.5


async def arm_until_accepted(
    send_arm: Callable[[], Awaitable[None]],
    *,
    not_yet: frozenset[str],
    left_s: Callable[[], float],
    reason: Callable[[], str],
    sleep: Callable[[float], Awaitable[None]],
    timeout_s: float,
    logger: logging.Logger,
) -> None:
    """ARM again every :data:`ARM_RETRY_S` while the refusal's result is in ``not_yet``
    (issue 16 #2: a cold PX4 answers TEMPORARILY_REJECTED for ~4.3 s, MAVSDK reports it
    as COMMAND_DENIED; ArduCopter FAILED for ~42 s), saying so once with the autopilot's
    ``reason()`` (its last STATUSTEXT, which may follow the answer: said after the pause);
    a refusal that is final, or one at the end of ``left_s()``, raises CommandDenied with it."""
    said = False
    while True:
        try:
            await send_arm()
            return
        except CommandDenied as e:
            if e.result not in not_yet or left_s() <= ARM_RETRY_S:
                raise CommandDenied(e.command, e.result, reason()) from None
            await sleep(ARM_RETRY_S)
            if not said:
                logger.info(
                    "arm: %s (%s); asking again until %g s have passed",
                    e.result,
                    reason() or "no reason given",
                    timeout_s,
                )
                said = True


def check_command(cmd: BodyVelocityCommand) -> None:
    """Refuse to put NaN or infinity on the wire; the message names the field."""
    if not np.all(np.isfinite(cmd.v_level_frd_m_s)):
        raise ValueError(
            f"BodyVelocityCommand.v_level_frd_m_s: must be finite, got {cmd.v_level_frd_m_s}"
        )
    if not math.isfinite(cmd.yaw_rate_rad_s):
        raise ValueError(
            f"BodyVelocityCommand.yaw_rate_rad_s: must be finite, got {cmd.yaw_rate_rad_s}"
        )


# --- the protocol -----------------------------------------------------------------------


@runtime_checkable
class Autopilot(Protocol):
    """A vehicle's autopilot as the companion app sees it.

    Life cycle: ``connect`` -> ``wait_ready`` -> ``arm`` -> ``takeoff`` ->
    ``start_offboard`` -> ``send_velocity_body`` at a fixed rate (> 2 Hz; PX4 falls back
    to its offboard-loss failsafe after COM_OF_LOSS_T = 1 s of silence, ArduPilot stops
    after GUID_TIMEOUT = 3 s) -> ``stop_offboard`` (hold) -> ``land`` -> ``close``.
    """

    name: str
    #: What every wait for the vehicle runs on (its polls and timeouts): a
    #: :class:`~i2s_flight.frame_clock.WallClock` unless the app handed another clock to
    #: the backend at construction (``clock=``); the runtime reads its timing here too.
    clock: TickClock

    async def connect(self, timeout_s: float = 10.0) -> None:
        """Open the link and wait for the first autopilot HEARTBEAT (ConnectionTimeout)."""
        ...

    async def wait_ready(self, timeout_s: float = 20.0) -> None:
        """Wait for a position estimate, a home position and healthy sensors (NotReady)."""
        ...

    def telemetry(self) -> Telemetry:
        """The latest snapshot; never blocks."""
        ...

    async def arm(self, timeout_s: float = 5.0) -> None:
        """Arm and wait until the HEARTBEAT shows armed."""
        ...

    async def disarm(self, timeout_s: float = 5.0) -> None:
        """Disarm (on the ground) and wait until the HEARTBEAT shows disarmed."""
        ...

    async def takeoff(self, alt_m: float | None = None, timeout_s: float = 30.0) -> None:
        """Climb to ``alt_m`` above home (None: the autopilot's default); returns once the
        climb is over (:func:`at_takeoff_height`)."""
        ...

    async def land(self, timeout_s: float = 60.0, wait: bool = True) -> None:
        """Land in place; with ``wait`` return once on the ground and disarmed."""
        ...

    async def hold(self, timeout_s: float = 5.0) -> None:
        """Hover in place (PX4 AUTO.LOITER, ArduPilot LOITER); returns once the mode shows."""
        ...

    async def rtl(self, timeout_s: float = 5.0) -> None:
        """Return to launch; returns once the mode shows (not when home)."""
        ...

    async def start_offboard(self, initial: BodyVelocityCommand, timeout_s: float = 5.0) -> None:
        """Stream ``initial`` first (PX4's proof of life), then switch to the offboard mode
        (PX4 OFFBOARD, ArduPilot GUIDED); returns once the HEARTBEAT shows it. From then on
        the caller must keep calling :meth:`send_velocity_body` at > 2 Hz."""
        ...

    async def send_velocity_body(self, cmd: BodyVelocityCommand) -> None:
        """Send ONE setpoint: body velocity (yaw-aligned, level: z stays down) and yaw rate."""
        ...

    async def stop_offboard(self, timeout_s: float = 5.0) -> None:
        """Leave offboard control for hold."""
        ...

    async def close(self) -> None:
        """Stop every task and thread and release the link; idempotent."""
        ...


AUTOPILOTS: Registry[Autopilot] = Registry("autopilot")
