"""The pymavlink backend's command plumbing: COMMAND_LONG until its ACK, parameters, modes.

Commands go as COMMAND_LONG, resent up to 3 times 0.5 s apart until the matching
COMMAND_ACK arrives (IN_PROGRESS extends the wait to 3 s). Every mode change waits until
the autopilot's HEARTBEAT shows the new mode.
"""

from __future__ import annotations

import asyncio
import math
import struct
import time
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as m2

from i2s_flight.autopilot.base import (
    CommandDenied,
    CommandTimeout,
    NotConnected,
    RecentTexts,
    StateTimeout,
    Telemetry,
    said_since,
    wait_for_state,
)
from i2s_flight.autopilot.mavlink_dialect import Dialect, command_name, result_name
from i2s_flight.frame_clock import TickClock

MODE_CONFIRM_S = 2.5  # a HEARTBEAT comes at 1 Hz (wall clock): allow two and a half
HOME_REQUEST_PERIOD_S = 2.0
PX4_INT_TYPES = (
    m2.MAV_PARAM_TYPE_UINT8,
    m2.MAV_PARAM_TYPE_INT8,
    m2.MAV_PARAM_TYPE_UINT16,
    m2.MAV_PARAM_TYPE_INT16,
    m2.MAV_PARAM_TYPE_UINT32,
    m2.MAV_PARAM_TYPE_INT32,
)


class Deadline:
    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self._end = time.monotonic() + timeout_s

    def left(self, floor_s: float = 0.05) -> float:
        return max(floor_s, self._end - time.monotonic())


class MavlinkCommands:
    """The command half of :class:`~i2s_flight.autopilot.mavlink.MavlinkAutopilot` (a mixin:
    the attributes below are set by its ``__init__``)."""

    name: str
    dialect: Dialect | None
    clock: TickClock
    _conn: Any
    _closed: bool
    _tx: Any
    _target: tuple[int, int]
    _armed: bool
    _command_lock: asyncio.Lock
    _acks: dict[int, asyncio.Future[Any]]
    _param_waiters: dict[str, asyncio.Future[Any]]
    _command_timeout_s: float
    _command_attempts: int
    _last_home_request: float
    _texts: RecentTexts  # the autopilot's recent STATUSTEXTs (MavlinkReceiver's)

    def telemetry(self) -> Telemetry:  # MavlinkReceiver's, first in the MRO
        raise NotImplementedError

    def _require(self, what: str) -> Dialect:
        if self._conn is None or self._closed or self.dialect is None:
            raise NotConnected(f"{self.name}.{what}")
        return self.dialect

    def _params(self, params: tuple[float, ...]) -> list[float]:
        assert self.dialect is not None
        if len(params) > 7:
            raise ValueError(f"COMMAND_LONG takes 7 params, got {len(params)}")
        return [float(p) for p in params] + [self.dialect.unused_param] * (7 - len(params))

    def _send_command_long(self, command: int, confirmation: int, params: list[float]) -> None:
        self._tx.command_long_send(self._target[0], self._target[1], command, confirmation, *params)

    def _command_nowait(self, command: int, *params: float) -> None:
        """Fire and forget (stream-rate and message requests); the ACK is only logged."""
        self._send_command_long(command, 0, self._params(params))

    def _request_home(self) -> None:
        now = time.monotonic()
        if now - self._last_home_request >= HOME_REQUEST_PERIOD_S:
            self._last_home_request = now
            self._command_nowait(m2.MAV_CMD_REQUEST_MESSAGE, m2.MAVLINK_MSG_ID_HOME_POSITION)

    async def _command(self, command: int, *params: float) -> None:
        """COMMAND_LONG until the matching COMMAND_ACK: ACCEPTED returns, any other final
        result raises CommandDenied, silence raises CommandTimeout."""
        name = command_name(command)
        full = self._params(params)
        loop = asyncio.get_running_loop()
        async with self._command_lock:
            try:
                for attempt in range(self._command_attempts):
                    self._send_command_long(command, attempt, full)
                    wait_s = self._command_timeout_s
                    while True:
                        fut: asyncio.Future[Any] = loop.create_future()
                        self._acks[command] = fut
                        try:
                            ack = await asyncio.wait_for(fut, wait_s)
                        except TimeoutError:
                            break  # resend
                        if ack.result == m2.MAV_RESULT_IN_PROGRESS:
                            wait_s = 3.0
                            continue
                        if ack.result == m2.MAV_RESULT_ACCEPTED:
                            return
                        raise CommandDenied(name, result_name(ack.result))
            finally:
                self._acks.pop(command, None)
        raise CommandTimeout(name, self._command_attempts, self._command_timeout_s)

    async def _param(self, name: str, value: float | None = None) -> float:
        """Set (``value``) or read a parameter; returns the value the autopilot echoes."""
        assert self.dialect is not None
        loop = asyncio.get_running_loop()
        what = f"PARAM_SET {name}={value}" if value is not None else f"PARAM_REQUEST_READ {name}"
        try:
            for _ in range(self._command_attempts):
                fut: asyncio.Future[Any] = loop.create_future()
                self._param_waiters[name] = fut
                if value is None:
                    self._tx.param_request_read_send(
                        self._target[0], self._target[1], name.encode(), -1
                    )
                else:
                    self._tx.param_set_send(
                        self._target[0],
                        self._target[1],
                        name.encode(),
                        float(value),
                        m2.MAV_PARAM_TYPE_REAL32,
                    )
                try:
                    msg = await asyncio.wait_for(fut, self._command_timeout_s)
                except TimeoutError:
                    continue
                got = float(msg.param_value)
                if self.dialect.name == "px4" and msg.param_type in PX4_INT_TYPES:
                    got = float(struct.unpack("<i", struct.pack("<f", got))[0])  # bytewise
                if value is not None and not math.isclose(got, value, rel_tol=1e-5, abs_tol=1e-6):
                    raise CommandDenied(what, f"value {got}", "the autopilot kept its own value")
                return got
        finally:
            self._param_waiters.pop(name, None)
        raise CommandTimeout(what, self._command_attempts, self._command_timeout_s)

    async def _set_mode(self, mode: str, deadline: Deadline) -> None:
        dialect = self._require(f"set mode {mode}")
        main, sub = dialect.set_mode_params(mode)
        base = m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            m2.MAV_MODE_FLAG_SAFETY_ARMED if self._armed else 0
        )
        mark = self._texts.count
        await self._command(m2.MAV_CMD_DO_SET_MODE, base, main, sub)
        # An ACCEPTED is not the mode: PX4 acknowledges OFFBOARD without a setpoint stream
        # and stays where it is ("Switching to Offboard is currently not available").
        try:
            await wait_for_state(
                self.telemetry,
                lambda t: t.mode == mode,
                what=f"mode {mode} in the HEARTBEAT",
                timeout_s=min(deadline.left(), MODE_CONFIRM_S),
                clock=self.clock,
            )
        except StateTimeout as e:
            raise said_since(e, self._texts, mark) from None
