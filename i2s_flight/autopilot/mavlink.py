"""pymavlink backend: MAVLink 2 over any link, PX4 or ArduPilot dialect.

One reader thread does the blocking ``recv_match`` and hands every message to the event
loop (``call_soon_threadsafe``); all state lives on the loop thread. A task sends our own
HEARTBEAT at 1 Hz (and asks for HOME_POSITION until it comes). Commands go as
COMMAND_LONG, resent up to 3 times 0.5 s apart until the matching COMMAND_ACK arrives
(IN_PROGRESS extends the wait to 3 s). Every mode change waits until the autopilot's
HEARTBEAT shows the new mode.

Where PX4 and ArduPilot differ (:class:`Dialect`):

=====================  =======================================  ===============================
                       PX4                                      ArduCopter
=====================  =======================================  ===============================
offboard mode          OFFBOARD (DO_SET_MODE main 6)            GUIDED (4)
hold                   AUTO.LOITER "HOLD" (main 4, sub 3)       LOITER (5)
takeoff                MIS_TAKEOFF_ALT param, NAV_TAKEOFF NaN   GUIDED, NAV_TAKEOFF param7 = alt
setpoint frame         BODY_NED (8)                             BODY_OFFSET_NED (9)
unused command params  NaN                                      0
=====================  =======================================  ===============================

Both take SET_POSITION_TARGET_LOCAL_NED with type_mask 0x5C7: velocity and yaw rate,
position, acceleration and yaw ignored. A yaw rate of 0 holds the heading (masking the
yaw rate as well would let ArduCopter turn toward the direction of travel).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import struct
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from i2s_flight.autopilot import modes
from i2s_flight.autopilot.base import (
    IN_AIR_STATES,
    LANDED_ON_GROUND,
    LANDED_UNKNOWN,
    AutopilotError,
    CommandDenied,
    CommandTimeout,
    ConnectionTimeout,
    NotConnected,
    NotReady,
    StateTimeout,
    Telemetry,
    at_takeoff_height,
    check_command,
    ready_check,
    wait_for_state,
)
from i2s_flight.autopilot.mavlink_checks import MessageGate
from i2s_flight.autopilot.mavlink_tcp import TcpClosed
from i2s_flight.autopilot.origin import PositionOrigin
from i2s_flight.autopilot.signing import RefusalLog, SignedLink, SigningKey, signing_hint
from i2s_flight.autopilot.url import ConnectionUrl, parse_url
from i2s_flight.frame_clock import TickClock, WallClock
from i2s_flight.types import BodyVelocityCommand

log = logging.getLogger(__name__)

m2 = mavlink2
BODY_VELOCITY_YAW_RATE_MASK = 0x5C7  # ignore position (0-2), acceleration (6-8), yaw (10)
PROOF_OF_LIFE_S = 0.3  # stream this long before asking for offboard
PROOF_OF_LIFE_RATE_HZ = 20.0
MODE_CONFIRM_S = 2.5  # a HEARTBEAT comes at 1 Hz (wall clock): allow two and a half
HOME_REQUEST_PERIOD_S = 2.0
ARM_RETRY_S = 0.5  # between ARMs while the pre-arm checks still fail
DEFAULT_ARDUPILOT_TAKEOFF_ALT_M = 2.5  # ArduCopter has no parameter for a GUIDED takeoff height
_PX4_INT_TYPES = (
    m2.MAV_PARAM_TYPE_UINT8,
    m2.MAV_PARAM_TYPE_INT8,
    m2.MAV_PARAM_TYPE_UINT16,
    m2.MAV_PARAM_TYPE_INT16,
    m2.MAV_PARAM_TYPE_UINT32,
    m2.MAV_PARAM_TYPE_INT32,
)
# Sensor bits wait_ready requires healthy when present and enabled (MAV_SYS_STATUS_SENSOR).
_READY_SENSORS = {
    m2.MAV_SYS_STATUS_SENSOR_3D_GYRO: "gyro",
    m2.MAV_SYS_STATUS_SENSOR_3D_ACCEL: "accel",
    m2.MAV_SYS_STATUS_SENSOR_3D_MAG: "mag",
    m2.MAV_SYS_STATUS_SENSOR_GPS: "gps",
    m2.MAV_SYS_STATUS_SENSOR_OPTICAL_FLOW: "optical flow",
    m2.MAV_SYS_STATUS_SENSOR_VISION_POSITION: "vision position",
}
# Not the pre-arm check: PX4 reports it only in ``health`` and both fail it for seconds
# after a cold boot (issue 16 #2); ``arm`` asks again while the answer is "not yet", on
# the flight's clock (in deterministic lockstep, sim time moves only once the flight runs).


# What the reader hands to the loop; PX4 at 4x sim speed sends ~1000 messages a second.
_HANDLED = frozenset(
    {
        "HEARTBEAT",
        "LOCAL_POSITION_NED",
        "ATTITUDE_QUATERNION",
        "ATTITUDE",
        "EXTENDED_SYS_STATE",
        "SYS_STATUS",
        "HOME_POSITION",
        "COMMAND_ACK",
        "PARAM_VALUE",
        "STATUSTEXT",
    }
)


@dataclass(frozen=True)
class Dialect:
    """What one autopilot family needs on the wire; see the table in the module doc."""

    name: Literal["px4", "ardupilot"]
    autopilot_id: int  # HEARTBEAT.autopilot
    unused_param: float
    offboard_mode: str
    hold_mode: str
    setpoint_frame: int
    mode_name: Callable[[int], str]  # HEARTBEAT.custom_mode -> name
    set_mode: Mapping[str, tuple[int, int]]  # name -> DO_SET_MODE (param2, param3)
    takeoff_alt_param: str | None  # PX4: the climb target is a parameter
    takeoff_mode: str | None  # ArduPilot: takeoff only in GUIDED
    message_rates_hz: Mapping[int, float]  # SET_MESSAGE_INTERVAL at connect
    # Arming: the mode to be in first (ArduCopter refuses to arm in LAND, where every
    # mission ends: "Arm: LAND mode not armable"), the modes that must be left first
    # (PX4 refuses LAND and RTL), and the answers that mean "not yet" (pre-arm checks).
    arm_mode: str | None
    not_armable: frozenset[str]
    arm_not_yet: frozenset[int]

    def set_mode_params(self, mode: str) -> tuple[int, int]:
        try:
            return self.set_mode[mode]
        except KeyError:
            raise ValueError(
                f"{self.name}: cannot set mode {mode!r}; known: {', '.join(sorted(self.set_mode))}"
            ) from None


PX4 = Dialect(
    name="px4",
    autopilot_id=m2.MAV_AUTOPILOT_PX4,
    unused_param=math.nan,
    offboard_mode="OFFBOARD",
    hold_mode="HOLD",
    setpoint_frame=m2.MAV_FRAME_BODY_NED,
    mode_name=modes.px4_mode_name,
    set_mode=modes.PX4_SET_MODE,
    takeoff_alt_param="MIS_TAKEOFF_ALT",
    takeoff_mode=None,
    arm_mode=None,
    not_armable=frozenset({"LAND", "RTL"}),
    # "Arming denied: Resolve system health failures first" for ~4.3 s after a cold boot.
    arm_not_yet=frozenset({m2.MAV_RESULT_TEMPORARILY_REJECTED}),
    # PX4 streams the rest by default on the onboard link; MAVSDK asks for this one too.
    message_rates_hz={m2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0},
)
ARDUPILOT = Dialect(
    name="ardupilot",
    autopilot_id=m2.MAV_AUTOPILOT_ARDUPILOTMEGA,
    unused_param=0.0,
    offboard_mode="GUIDED",
    hold_mode="LOITER",
    setpoint_frame=m2.MAV_FRAME_BODY_OFFSET_NED,
    mode_name=modes.arducopter_mode_name,
    set_mode={name: (number, 0) for name, number in modes.ARDUCOPTER_NUMBER.items()},
    takeoff_alt_param=None,
    takeoff_mode="GUIDED",
    arm_mode="GUIDED",
    not_armable=frozenset(),
    # ArduCopter answers FAILED with "PreArm: ..."/"Arm: ..." texts until its checks pass.
    arm_not_yet=frozenset({m2.MAV_RESULT_FAILED, m2.MAV_RESULT_TEMPORARILY_REJECTED}),
    message_rates_hz={
        m2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 30.0,
        m2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 30.0,
        m2.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: 5.0,
        m2.MAVLINK_MSG_ID_SYS_STATUS: 2.0,
    },
)
DIALECTS: Mapping[str, Dialect] = {"px4": PX4, "ardupilot": ARDUPILOT}
_BY_AUTOPILOT_ID = {d.autopilot_id: d for d in DIALECTS.values()}


def _command_name(command: int) -> str:
    entry = m2.enums["MAV_CMD"].get(command)
    return entry.name if entry is not None else f"MAV_CMD {command}"


def _result_name(result: int) -> str:
    entry = m2.enums["MAV_RESULT"].get(result)
    return entry.name if entry is not None else f"MAV_RESULT {result}"


def _yaw_from_q(q: np.ndarray) -> float:
    w, x, y, z = q
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def _q_from_euler(roll: float, pitch: float, yaw: float) -> np.ndarray:
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )


class _Deadline:
    def __init__(self, timeout_s: float) -> None:
        self.timeout_s = timeout_s
        self._end = time.monotonic() + timeout_s

    def left(self, floor_s: float = 0.05) -> float:
        return max(floor_s, self._end - time.monotonic())


class MavlinkAutopilot:
    """The :class:`~i2s_flight.autopilot.base.Autopilot` protocol over pymavlink.

    ``dialect``: ``"auto"`` (from HEARTBEAT.autopilot), ``"px4"`` or ``"ardupilot"``.
    We identify as ``source_system``/``source_component`` (MAVSDK's ground-station ids by
    default; a companion on the vehicle may use the vehicle's sysid and 191).

    ``signing``: a MAVLink 2 signing key (:mod:`i2s_flight.autopilot.signing`). With one,
    everything we send is signed and anything the autopilot sends unsigned, badly signed
    or replayed is dropped (counted in :attr:`signing_refused`, logged every 5 s at most).
    Sending has its own ``MAVLink`` object: the reader thread moves the receiving one's
    timestamp, which must never race the timestamp we sign with.
    """

    name = "mavlink"

    def __init__(
        self,
        url: str | ConnectionUrl,
        *,
        dialect: Literal["auto", "px4", "ardupilot"] = "auto",
        source_system: int = 245,
        source_component: int = m2.MAV_COMP_ID_MISSIONPLANNER,
        heartbeat_type: int = m2.MAV_TYPE_GCS,
        target_system: int = 0,
        command_timeout_s: float = 0.5,
        command_attempts: int = 3,
        signing: SigningKey | None = None,
    ) -> None:
        self.url = parse_url(url)
        self._signing_key = signing
        self._tx: Any = None  # the MAVLink object we send with
        self._tx_signing: SignedLink | None = None
        self._rx_signing: SignedLink | None = None
        if dialect != "auto" and dialect not in DIALECTS:
            raise ValueError(
                f"MavlinkAutopilot.dialect: expected auto, px4 or ardupilot, got {dialect!r}"
            )
        if not 1 <= source_system <= 255 or not 0 <= source_component <= 255:
            raise ValueError(
                f"MavlinkAutopilot: source_system 1..255 and source_component 0..255, "
                f"got {source_system}/{source_component}"
            )
        if command_attempts < 1 or not command_timeout_s > 0:
            raise ValueError(
                f"MavlinkAutopilot: command_attempts >= 1 and command_timeout_s > 0, "
                f"got {command_attempts} and {command_timeout_s}"
            )
        self._forced: Dialect | None = DIALECTS[dialect] if dialect != "auto" else None
        self.dialect: Dialect | None = self._forced
        self._source = (source_system, source_component)
        self._heartbeat_type = heartbeat_type
        self._target = (target_system, 0)  # component learnt from the first HEARTBEAT
        self._command_timeout_s = command_timeout_s
        self._command_attempts = command_attempts

        self._conn: Any = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._reader: threading.Thread | None = None
        self._stop = threading.Event()
        self._heartbeat_task: asyncio.Task[None] | None = None
        self._heard = asyncio.Event()
        self._command_lock = asyncio.Lock()
        self._acks: dict[int, asyncio.Future[Any]] = {}
        self._param_waiters: dict[str, asyncio.Future[Any]] = {}
        self._t0 = time.monotonic()
        self._closed = False
        # What waits for a state run on; a runtime on a deterministic lockstep SITL sets
        # its frame clock here for the flight (i2s_flight.frame_clock).
        self.clock: TickClock = WallClock()

        # Vehicle state, written only on the loop thread.
        self._stamp_s = math.nan
        self._p_local = np.full(3, np.nan)
        self._v_ned = np.full(3, np.nan)
        self._q = np.full(4, np.nan)
        self._have_quaternion = False
        self._yaw = math.nan
        self._armed = False
        self._mode = "UNKNOWN"
        self._landed_state = LANDED_UNKNOWN
        self._last_heartbeat = -math.inf
        self._last_position = -math.inf
        self._home_local: np.ndarray | None = None
        self._origin = PositionOrigin()  # home x/y, the ground's z (not home's: it moves)
        self._sys_status: tuple[int, int, int] | None = None  # present, enabled, health
        self._last_home_request = -math.inf
        self._last_text = ""  # the autopilot's last STATUSTEXT, for a refusal's reason
        self._autopilot_signs = False  # its HEARTBEATs come signed
        self._tcp_closed: TcpClosed | None = None  # a TCP link's one "closed" line
        self._gate = MessageGate()  # NaN/inf/out-of-range telemetry is refused and logged

    # --- link -----------------------------------------------------------------------
    async def connect(self, timeout_s: float = 10.0) -> None:
        """1. open the link, 2. start the reader and our heartbeat, 3. wait for the
        autopilot's HEARTBEAT, 4. pick the dialect, 5. ask for the telemetry it needs."""
        if self._conn is not None:
            return
        if self._closed:
            raise AutopilotError(f"{self.name}: closed; make a new one to reconnect")
        self._loop = asyncio.get_running_loop()
        device, baud = self.url.pymavlink
        deadline = time.monotonic() + timeout_s
        try:
            self._conn = await asyncio.wait_for(
                asyncio.to_thread(self._open, device, baud, deadline), timeout_s
            )
        except TimeoutError:
            raise ConnectionTimeout(str(self.url), timeout_s, "opening the link") from None
        except (OSError, ValueError) as e:
            # the baud rate only means something on a serial port
            how = f"{device}, baud {baud}" if self.url.scheme == "serial" else device
            raise AutopilotError(f"cannot open {self.url} ({how}): {e}") from e
        self._setup_signing(self._conn)
        self._t0 = time.monotonic()
        self._reader = threading.Thread(
            target=self._read_loop, name=f"mavlink-rx {self.url}", daemon=True
        )
        self._reader.start()
        self._heartbeat_task = asyncio.create_task(self._heartbeat_loop(), name="mavlink-heartbeat")
        if self.url.listens:  # nothing else is said while an autopilot has to find us
            log.info(
                "waiting up to %.0f s for an autopilot's HEARTBEAT on %s (it sends to this "
                "port: PX4 SITL's offboard link, a telemetry radio's forward)",
                timeout_s,
                self.url,
            )
        try:
            await asyncio.wait_for(self._heard.wait(), timeout_s)
        except TimeoutError:
            await self.close()
            raise ConnectionTimeout(
                str(self.url), timeout_s, signing_hint(self.signing_refused)
            ) from None
        assert self.dialect is not None
        log.info(
            "connected to %s: system %d component %d, %s dialect",
            self.url,
            self._target[0],
            self._target[1],
            self.dialect.name,
        )
        for msg_id, rate_hz in self.dialect.message_rates_hz.items():
            self._command_nowait(m2.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz)
        self._request_home()

    def _open(self, device: str, baud: int, deadline: float = math.inf) -> Any:
        # TCP: one connect attempt per call (pymavlink's own retries print "Connection
        # refused sleeping" to stdout each time); retried here until the deadline, said once.
        retry = self.url.scheme == "tcpout"
        kw: dict[str, Any] = {"retries": 1} if retry else {}
        said = False
        while True:
            try:
                conn = mavutil.mavlink_connection(
                    device,
                    baud=baud,
                    source_system=self._source[0],
                    source_component=self._source[1],
                    **kw,
                )
                break
            except ConnectionRefusedError as e:
                if not retry or time.monotonic() + 0.5 >= deadline:
                    raise
                if not said:
                    log.info("autopilot: %s refused (%s); retrying until the timeout", self.url, e)
                    said = True
                time.sleep(0.5)
        if retry:
            self._tcp_closed = TcpClosed(conn, str(self.url))
        # MAVLink 2 from the first byte, without touching pymavlink's process-wide dialect.
        conn.mav = mavlink2.MAVLink(conn, srcSystem=self._source[0], srcComponent=self._source[1])
        conn.mav.robust_parsing = True
        conn.WIRE_PROTOCOL_VERSION = "2.0"
        return conn

    def _setup_signing(self, conn: Any) -> None:
        key = self._signing_key
        if key is None:
            self._tx = conn.mav
            return
        self._tx = mavlink2.MAVLink(conn, srcSystem=self._source[0], srcComponent=self._source[1])
        self._tx_signing = SignedLink(self._tx, key)
        self._refusal_log = RefusalLog(log, str(self.url))
        self._rx_signing = SignedLink(
            conn.mav, key, sign_outgoing=False, on_refusal=self._refusal_log
        )
        log.info("%s: MAVLink 2 signing on (key %s, %s)", self.url, key.fingerprint, key.source)

    @property
    def signing_refused(self) -> dict[str, int]:
        """Messages dropped for their signature, by reason (unsigned, replay, ...)."""
        return dict(self._rx_signing.refused) if self._rx_signing is not None else {}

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
            if msg is None or msg.get_type() not in _HANDLED:
                continue
            try:
                loop.call_soon_threadsafe(self._on_message, msg)
            except RuntimeError:  # the loop is closed
                break

    async def _heartbeat_loop(self) -> None:
        while True:
            try:
                if self._tx_signing is not None:
                    self._tx_signing.tick()
                self._tx.heartbeat_send(
                    self._heartbeat_type, m2.MAV_AUTOPILOT_INVALID, 0, 0, m2.MAV_STATE_ACTIVE
                )
                if self._heard.is_set() and self._home_local is None:
                    self._request_home()
            except OSError as e:  # a serial port gone: keep trying, the reader reports too
                log.warning("mavlink heartbeat on %s: %s", self.url, e)
            await asyncio.sleep(1.0)

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._heartbeat_task is not None:
            self._heartbeat_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._heartbeat_task
        self._stop.set()
        if self._reader is not None:
            await asyncio.to_thread(self._reader.join, 2.0)
        for fut in [*self._acks.values(), *self._param_waiters.values()]:
            if not fut.done():  # a command still waiting fails as such, not as a cancellation
                fut.set_exception(NotConnected(f"{self.name}: closed while waiting for an answer"))
        if self._conn is not None:
            self._conn.close()

    # --- receiving --------------------------------------------------------------------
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
            self._yaw = _yaw_from_q(self._q)
            self._have_quaternion = True
        elif kind == "ATTITUDE":
            if not self._have_quaternion:
                self._q = _q_from_euler(msg.roll, msg.pitch, msg.yaw)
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
                        "COMMAND_ACK %s: %s", _command_name(msg.command), _result_name(msg.result)
                    )
        elif kind == "PARAM_VALUE":
            waiter = self._param_waiters.get(msg.param_id)
            if waiter is not None and not waiter.done():
                waiter.set_result(msg)
        elif kind == "STATUSTEXT":
            self._last_text = str(msg.text)
            log.info("autopilot: %s", msg.text)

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
            detected = _BY_AUTOPILOT_ID.get(msg.autopilot)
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

    # --- sending ----------------------------------------------------------------------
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
        name = _command_name(command)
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
                        raise CommandDenied(name, _result_name(ack.result))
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
                if self.dialect.name == "px4" and msg.param_type in _PX4_INT_TYPES:
                    got = float(struct.unpack("<i", struct.pack("<f", got))[0])  # bytewise
                if value is not None and not math.isclose(got, value, rel_tol=1e-5, abs_tol=1e-6):
                    raise CommandDenied(what, f"value {got}", "the autopilot kept its own value")
                return got
        finally:
            self._param_waiters.pop(name, None)
        raise CommandTimeout(what, self._command_attempts, self._command_timeout_s)

    async def _set_mode(self, mode: str, deadline: _Deadline) -> None:
        dialect = self._require(f"set mode {mode}")
        main, sub = dialect.set_mode_params(mode)
        base = m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            m2.MAV_MODE_FLAG_SAFETY_ARMED if self._armed else 0
        )
        await self._command(m2.MAV_CMD_DO_SET_MODE, base, main, sub)
        await wait_for_state(
            self.telemetry,
            lambda t: t.mode == mode,
            what=f"mode {mode} in the HEARTBEAT",
            timeout_s=min(deadline.left(), MODE_CONFIRM_S),
            clock=self.clock,
        )

    # --- the protocol -----------------------------------------------------------------
    async def wait_ready(self, timeout_s: float = 20.0) -> None:
        self._require("wait_ready")

        ready = ready_check(self._not_ready_reasons, timeout_s, log)
        try:
            await wait_for_state(
                self.telemetry, ready, what="ready", timeout_s=timeout_s, clock=self.clock
            )
        except StateTimeout as e:
            raise NotReady(self._not_ready_reasons(), timeout_s, e.last) from None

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
            reasons += [f"{label} unhealthy" for bit, label in _READY_SENSORS.items() if bad & bit]
        return reasons

    async def arm(self, timeout_s: float = 5.0) -> None:
        """Arm as a ground station does: first the mode to arm in (ArduPilot: GUIDED; PX4:
        out of LAND/RTL), then ARM, asked again while the answer is "not yet" (pre-arm
        checks still failing after a cold boot) until ``timeout_s``; the autopilot's own
        last text says why it refused."""
        dialect = self._require("arm")
        deadline = _Deadline(timeout_s)
        if self._armed:
            return
        if dialect.arm_mode is not None and self._mode != dialect.arm_mode:
            await self._set_mode(dialect.arm_mode, deadline)
        elif self._mode in dialect.not_armable:
            await self._set_mode(dialect.hold_mode, deadline)
        await self._arm_until_accepted(dialect, deadline, timeout_s)
        await wait_for_state(
            self.telemetry,
            lambda t: t.armed,
            what="armed",
            timeout_s=deadline.left(),
            clock=self.clock,
        )

    async def _arm_until_accepted(
        self, dialect: Dialect, deadline: _Deadline, timeout_s: float
    ) -> None:
        said = False
        while True:
            try:
                await self._command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0)
                return
            except CommandDenied as e:
                why = self._last_text
                not_yet = e.result in {_result_name(r) for r in dialect.arm_not_yet}
                if not not_yet or deadline.left() <= ARM_RETRY_S:
                    raise CommandDenied(e.command, e.result, why) from None
                if not said:
                    log.info(
                        "arm: %s (%s); asking again until %g s have passed",
                        e.result,
                        why or "no reason given",
                        timeout_s,
                    )
                    said = True
            await self.clock.sleep(ARM_RETRY_S)

    async def disarm(self, timeout_s: float = 5.0) -> None:
        self._require("disarm")
        deadline = _Deadline(timeout_s)
        if not self._armed:
            return
        await self._command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 0.0, 0.0)
        await wait_for_state(
            self.telemetry,
            lambda t: not t.armed,
            what="disarmed",
            timeout_s=deadline.left(),
            clock=self.clock,
        )

    async def takeoff(self, alt_m: float | None = None, timeout_s: float = 30.0) -> None:
        """1. the target height (PX4: MIS_TAKEOFF_ALT, set or read), 2. ArduPilot: GUIDED,
        3. NAV_TAKEOFF, 4. wait until within 0.2 m of the target with the climb
        stopped (fails if it disarms)."""
        dialect = self._require("takeoff")
        deadline = _Deadline(timeout_s)
        if alt_m is not None and not (math.isfinite(alt_m) and alt_m > 0):
            raise ValueError(f"takeoff: alt_m must be finite and > 0, got {alt_m}")
        unused = dialect.unused_param
        if dialect.takeoff_alt_param is not None:
            target_m = await self._param(dialect.takeoff_alt_param, alt_m)
            await self._command(m2.MAV_CMD_NAV_TAKEOFF, *[unused] * 7)
        else:
            target_m = alt_m if alt_m is not None else DEFAULT_ARDUPILOT_TAKEOFF_ALT_M
            if dialect.takeoff_mode is not None and self._mode != dialect.takeoff_mode:
                await self._set_mode(dialect.takeoff_mode, deadline)
            await self._command(m2.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, unused, 0, 0, target_m)
        await wait_for_state(
            self.telemetry,
            lambda t: at_takeoff_height(t, target_m),
            what=f"takeoff to {target_m:.2f} m",
            timeout_s=deadline.left(),
            fail=lambda t: None if t.armed else "disarmed",
            clock=self.clock,
        )

    async def land(self, timeout_s: float = 60.0, wait: bool = True) -> None:
        self._require("land")
        deadline = _Deadline(timeout_s)
        await self._command(m2.MAV_CMD_NAV_LAND)
        if wait:
            await wait_for_state(
                self.telemetry,
                lambda t: not t.armed and t.landed_state in (LANDED_ON_GROUND, LANDED_UNKNOWN),
                what="landed and disarmed",
                timeout_s=deadline.left(),
                clock=self.clock,
            )

    async def hold(self, timeout_s: float = 5.0) -> None:
        dialect = self._require("hold")
        await self._set_mode(dialect.hold_mode, _Deadline(timeout_s))

    async def rtl(self, timeout_s: float = 5.0) -> None:
        self._require("rtl")
        deadline = _Deadline(timeout_s)
        await self._command(m2.MAV_CMD_NAV_RETURN_TO_LAUNCH)
        await wait_for_state(
            self.telemetry,
            lambda t: t.mode == "RTL",
            what="mode RTL",
            timeout_s=deadline.left(),
            clock=self.clock,
        )

    async def start_offboard(self, initial: BodyVelocityCommand, timeout_s: float = 5.0) -> None:
        """1. stream ``initial`` at 20 Hz for 0.3 s (proof of life), 2. switch mode while
        still streaming, 3. stop our stream: from here on the caller streams."""
        dialect = self._require("start_offboard")
        check_command(initial)
        deadline = _Deadline(timeout_s)

        streamer = self.clock.repeat(
            lambda: self._send_setpoint(initial), 1.0 / PROOF_OF_LIFE_RATE_HZ
        )
        try:
            await self.clock.sleep(PROOF_OF_LIFE_S)
            await self._set_mode(dialect.offboard_mode, deadline)
        finally:
            streamer.cancel()
            if isinstance(streamer, asyncio.Future):
                with contextlib.suppress(asyncio.CancelledError):
                    await streamer
        self._send_setpoint(initial)

    async def send_velocity_body(self, cmd: BodyVelocityCommand) -> None:
        self._require("send_velocity_body")
        check_command(cmd)
        self._send_setpoint(cmd)

    def _send_setpoint(self, cmd: BodyVelocityCommand) -> None:
        assert self.dialect is not None
        vx, vy, vz = (float(v) for v in cmd.v_body_frd_m_s)
        self._tx.set_position_target_local_ned_send(
            int((time.monotonic() - self._t0) * 1000) & 0xFFFFFFFF,
            self._target[0],
            self._target[1],
            self.dialect.setpoint_frame,
            BODY_VELOCITY_YAW_RATE_MASK,
            0.0,
            0.0,
            0.0,
            vx,
            vy,
            vz,
            0.0,
            0.0,
            0.0,
            0.0,
            float(cmd.yaw_rate_rad_s),
        )

    async def stop_offboard(self, timeout_s: float = 5.0) -> None:
        await self.hold(timeout_s)
