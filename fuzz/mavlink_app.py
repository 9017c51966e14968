"""Target ``mavlink_app``: MAVLink bytes into the app's pymavlink backend.

The input is split into chunks as for the shim (:func:`fuzz.mavlink_shim.split`; each
chunk raw MAVLink or a well-formed message of a type the backend handles, by
:func:`fuzz.mavframe.frame`), and the stream goes through the parser the backend opens (``mavlink2.MAVLink`` with robust
parsing, MAVLink 2 from the first byte) and every message its reader thread hands on
(``HANDLED``) through :meth:`MavlinkAutopilot._on_message`, as on the event loop.
A command and a parameter read are pending, so COMMAND_ACK and PARAM_VALUE meet a waiter.

Property, after every message: nothing raised, and :meth:`telemetry` is valid: positions
and velocities all finite (or all NaN: unknown), the attitude a unit quaternion and a
yaw in [-pi, pi] (or NaN), the landed state a MAV_LANDED_STATE, the stamp finite and
>= 0; a pending waiter got only its own answer.
"""

from __future__ import annotations

import asyncio
import math
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from fuzz.mavframe import frame
from fuzz.mavlink_shim import split
from fuzz.targets import PropertyViolation
from i2s_flight.autopilot.base import Telemetry
from i2s_flight.autopilot.mavlink import MavlinkAutopilot
from i2s_flight.autopilot.mavlink_dialect import HANDLED

PENDING_COMMAND = mavlink2.MAV_CMD_COMPONENT_ARM_DISARM
PENDING_PARAM = "MIS_TAKEOFF_ALT"
ANGLE_TOL_RAD = 2e-3
NORM_TOL = 2e-2
TYPES = tuple(sorted(HANDLED))

_LOOP = asyncio.new_event_loop()  # futures need a loop; none has to run for set_result


def _vector(name: str, v: np.ndarray) -> None:
    nan = np.isnan(v)
    if not (nan.all() or np.isfinite(v).all()):
        raise PropertyViolation(f"telemetry.{name}: partly unknown or infinite: {v}")


def check_telemetry(t: Telemetry) -> None:
    _vector("p_ned_m", t.p_ned_m)
    _vector("v_ned_m_s", t.v_ned_m_s)
    _vector("q_ned_frd", t.q_ned_frd)
    q = t.q_ned_frd
    if np.isfinite(q).all() and abs(float(np.linalg.norm(q)) - 1.0) > NORM_TOL:
        raise PropertyViolation(f"telemetry.q_ned_frd: not a unit quaternion: {q}")
    if not (math.isnan(t.yaw_rad) or abs(t.yaw_rad) <= math.pi + ANGLE_TOL_RAD):
        raise PropertyViolation(f"telemetry.yaw_rad: {t.yaw_rad} is outside [-pi, pi]")
    if t.landed_state not in range(5):
        raise PropertyViolation(f"telemetry.landed_state: {t.landed_state} is no MAV_LANDED_STATE")
    if not (math.isnan(t.stamp_s) or (math.isfinite(t.stamp_s) and t.stamp_s >= 0)):
        raise PropertyViolation(f"telemetry.stamp_s: {t.stamp_s}")
    if not isinstance(t.mode, str) or not isinstance(t.armed, bool):
        raise PropertyViolation(f"telemetry.mode/armed: {t.mode!r}/{t.armed!r}")


class AppHarness:
    """A backend that was never connected: its receive path only, fed by hand."""

    def __init__(self) -> None:
        self.ap = MavlinkAutopilot("udpin://127.0.0.1:14772")
        self.parser = mavlink2.MAVLink(None)
        self.parser.robust_parsing = True
        self.ack: asyncio.Future[Any] = _LOOP.create_future()
        self.param: asyncio.Future[Any] = _LOOP.create_future()
        self.ap._acks[PENDING_COMMAND] = self.ack
        self.ap._param_waiters[PENDING_PARAM] = self.param

    def feed(self, data: bytes) -> int:
        """Parse ``data`` and hand on what the reader would; returns how many were handed."""
        try:
            msgs = self.parser.parse_buffer(data) or []
        except Exception as e:  # the reader thread would die on it
            raise PropertyViolation(f"the parser raised {type(e).__name__}: {e}") from e
        n = 0
        for msg in msgs:
            if msg.get_type() not in HANDLED:
                continue
            n += 1
            self.ap._on_message(msg)
            check_telemetry(self.ap.telemetry())
        if self.ack.done() and self.ack.result().command != PENDING_COMMAND:
            raise PropertyViolation(f"the pending command got {self.ack.result()}")
        if self.param.done() and self.param.result().param_id != PENDING_PARAM:
            raise PropertyViolation(f"the pending parameter read got {self.param.result()}")
        return n


def stream(data: bytes) -> bytes:
    """The byte stream the autopilot would send for this fuzz input."""
    return b"".join(
        frame(mavlink2, TYPES, chunk, seq) for seq, (chunk, _) in enumerate(split(data))
    )


def check(data: bytes) -> None:
    AppHarness().feed(stream(data))
