"""What the pymavlink backend receives: the reader thread and the vehicle state it keeps.

One reader thread does the blocking ``recv_match`` and hands every message it uses
(:data:`~i2s_flight.autopilot.mavlink_dialect.HANDLED`) to the event loop
(``call_soon_threadsafe``); all state lives on the loop thread.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as m2

from i2s_flight.autopilot.base import IN_AIR_STATES, LANDED_ON_GROUND, RecentTexts, Telemetry
from i2s_flight.autopilot.mavlink_checks import MessageGate
from i2s_flight.autopilot.mavlink_dialect import (
    BY_AUTOPILOT_ID,
    HANDLED,
    PX4,
    READY_SENSORS,
    Dialect,
    command_name,
    result_name,
)
from i2s_flight.autopilot.mavlink_tcp import TcpClosed
from i2s_flight.autopilot.origin import PositionOrigin
from i2s_flight.autopilot.signing import RefusalLog, SignedLink, SigningKey
from i2s_flight.autopilot.url import ConnectionUrl
from i2s_flight.frames import euler_to_matrix, matrix_to_euler, matrix_to_quat, quat_to_matrix

log = logging.getLogger("i2s_flight.autopilot.mavlink")


class MavlinkReceiver:
    """The receive half of :class:`~i2s_flight.autopilot.mavlink.MavlinkAutopilot` (a mixin:
    the attributes below are set by its ``__init__``)."""

    url: ConnectionUrl
    dialect: Dialect | None
    _forced: Dialect | None
    _conn: Any
    _loop: asyncio.AbstractEventLoop | None
    _stop: threading.Event
    _heard: asyncio.Event
    _target: tuple[int, int]
    _acks: dict[int, asyncio.Future[Any]]
    _param_waiters: dict[str, asyncio.Future[Any]]
    _rx_signing: SignedLink | None
    _refusal_log: RefusalLog
    _signing_key: SigningKey | None
    _tcp_closed: TcpClosed | None
    _gate: MessageGate
    _source: tuple[int, int]
    _stamp_s: float
    _p_local: np.ndarray
    _v_ned: np.ndarray
    _q: np.ndarray
    _have_quaternion: bool
    _yaw: float
    _armed: bool
    _mode: str
    _landed_state: int
    _last_heartbeat: float
    _last_position: float
    _home_local: np.ndarray | None
    _origin: PositionOrigin
    _sys_status: tuple[int, int, int] | None
    _last_text: str
    _texts: RecentTexts
    _autopilot_signs: bool

    def _read_loop(self) -> None:
        conn, loop = self._conn, self._loop
        assert loop is not None
        while not self._stop.is_set():
            try:
                msg = conn.recv_match(blocking=True, timeout=0.1)
            except (OSError, ValueError) as e:
                if self._stop.is_set():
                    break
                if self._tcp_closed is None or not self._tcp_closed.said:
                    log.warning("mavlink receive on %s: %s", self.url, e)
                time.sleep(0.1)
                continue
            if self._rx_signing is not None:
                self._refusal_log.flush()
            if msg is None or msg.get_type() not in HANDLED:
                continue
            try:
                loop.call_soon_threadsafe(self._on_message, msg)
            except RuntimeError:  # the loop is closed
                break

    def _on_message(self, msg: Any) -> None:
        kind = msg.get_type()
        if not self._gate.admit(msg):
            return
        src = (msg.get_srcSystem(), msg.get_srcComponent())
        if kind == "HEARTBEAT":
            self._on_heartbeat(msg, src)
            return
        if not self._heard.is_set() or src != self._target:
            return
        now = time.monotonic()
        if kind == "LOCAL_POSITION_NED":
            self._p_local = np.array([msg.x, msg.y, msg.z], dtype=float)
            self._v_ned = np.array([msg.vx, msg.vy, msg.vz], dtype=float)
            self._stamp_s = msg.time_boot_ms / 1000.0
            self._last_position = now
            self._origin.ground(self._p_local, self._on_ground_disarmed())
        elif kind == "ATTITUDE_QUATERNION":
            self._q = np.array([msg.q1, msg.q2, msg.q3, msg.q4], dtype=float)
            self._yaw = matrix_to_euler(quat_to_matrix(self._q))[2]
            self._have_quaternion = True
        elif kind == "ATTITUDE":
            if not self._have_quaternion:
                self._q = matrix_to_quat(euler_to_matrix(msg.roll, msg.pitch, msg.yaw))
                self._yaw = float(msg.yaw)
        elif kind == "EXTENDED_SYS_STATE":
            self._landed_state = int(msg.landed_state)
        elif kind == "SYS_STATUS":
            self._sys_status = (
                msg.onboard_control_sensors_present,
                msg.onboard_control_sensors_enabled,
                msg.onboard_control_sensors_health,
            )
        elif kind == "HOME_POSITION":
            self._home_local = np.array([msg.x, msg.y, msg.z], dtype=float)
            self._origin.home(self._home_local)
        elif kind == "COMMAND_ACK":
            if getattr(msg, "target_system", 0) in (0, self._source[0]):
                fut = self._acks.get(msg.command)
                if fut is not None and not fut.done():
                    fut.set_result(msg)
                else:
                    log.debug(
                        "COMMAND_ACK %s: %s", command_name(msg.command), result_name(msg.result)
                    )
        elif kind == "PARAM_VALUE":
            waiter = self._param_waiters.get(msg.param_id)
            if waiter is not None and not waiter.done():
                waiter.set_result(msg)
        elif kind == "STATUSTEXT":
            chunk = (str(msg.text), int(getattr(msg, "id", 0)), int(getattr(msg, "chunk_seq", 0)))
            for text in self._texts.add_message(*chunk):
                self._last_text = text
                log.info("autopilot: %s", text)

    def _on_heartbeat(self, msg: Any, src: tuple[int, int]) -> None:
        if msg.type == m2.MAV_TYPE_GCS or msg.autopilot == m2.MAV_AUTOPILOT_INVALID:
            return  # another ground station, a camera, ourselves
        buf = msg.get_msgbuf()
        # MAVLink 2's incompat_flags bit 0: the autopilot signs (we may send unsigned).
        self._autopilot_signs = len(buf) > 2 and buf[0] == 0xFD and bool(buf[2] & 0x01)
        if not self._heard.is_set():
            if self._target[0] not in (0, src[0]):
                return
            self._target = src
            detected = BY_AUTOPILOT_ID.get(msg.autopilot)
            if self._forced is None:
                if detected is None:
                    log.warning(
                        "HEARTBEAT.autopilot=%d is neither PX4 (12) nor ArduPilot (3): assuming PX4",
                        msg.autopilot,
                    )
                self.dialect = detected or PX4
            elif detected is not None and detected is not self._forced:
                log.warning(
                    "dialect forced to %s but the HEARTBEAT says %s",
                    self._forced.name,
                    detected.name,
                )
            self._heard.set()
        if src != self._target:
            return
        assert self.dialect is not None
        self._last_heartbeat = time.monotonic()
        self._armed = bool(msg.base_mode & m2.MAV_MODE_FLAG_SAFETY_ARMED)
        self._mode = self.dialect.mode_name(msg.custom_mode)

    def _on_ground_disarmed(self) -> bool:
        return not self._armed and self._landed_state == LANDED_ON_GROUND

    def telemetry(self) -> Telemetry:
        p = self._origin.relative(self._p_local)
        offboard_mode = self.dialect.offboard_mode if self.dialect else None
        return Telemetry(
            stamp_s=self._stamp_s,
            p_ned_m=p.copy(),
            v_ned_m_s=self._v_ned.copy(),
            q_ned_frd=self._q.copy(),
            yaw_rad=self._yaw,
            armed=self._armed,
            mode=self._mode,
            offboard=self._mode == offboard_mode,
            in_air=self._landed_state in IN_AIR_STATES,
            landed_state=self._landed_state,
            heartbeat_age_s=time.monotonic() - self._last_heartbeat,
            position_age_s=time.monotonic() - self._last_position,
            position_stamp_s=self._stamp_s,  # only LOCAL_POSITION_NED moves the stamp
        )

    def _not_ready_reasons(self) -> list[str]:
        reasons = []
        if time.monotonic() - self._last_position > 1.0:
            reasons.append("no LOCAL_POSITION_NED in the last second")
        if self._home_local is None:
            reasons.append("no HOME_POSITION yet")
            if self._autopilot_signs and self._signing_key is None:
                # It answers nothing we ask (home, stream rates) when it refuses unsigned
                # input: say so, not only "no HOME_POSITION" (issue 16 #9).
                reasons.append(
                    "the autopilot signs its messages and this app sends unsigned ones: if it "
                    "refuses unsigned input, give vehicle.signing its key"
                )
        if self._sys_status is None:
            reasons.append("no SYS_STATUS yet")
        else:
            present, enabled, health = self._sys_status
            bad = present & enabled & ~health
            reasons += [f"{label} unhealthy" for bit, label in READY_SENSORS.items() if bad & bit]
        return reasons
