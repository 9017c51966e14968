"""pymavlink backend: MAVLink 2 over any link, PX4 or ArduPilot dialect.

One reader thread does the blocking ``recv_match`` and hands every message to the event
loop (``call_soon_threadsafe``); all state lives on the loop thread. A task sends our own
HEARTBEAT at 1 Hz (and asks for HOME_POSITION until it comes). Commands go as
COMMAND_LONG, resent up to 3 times 0.5 s apart until the matching COMMAND_ACK arrives
(IN_PROGRESS extends the wait to 3 s). Every mode change waits until the autopilot's
HEARTBEAT shows the new mode.

The dialects (PX4, ArduCopter) are in :mod:`i2s_flight.autopilot.mavlink_dialect`; what
is received in :mod:`~i2s_flight.autopilot.mavlink_receive`, the command plumbing in
:mod:`~i2s_flight.autopilot.mavlink_commands`.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import threading
import time
from typing import Any, Literal

import numpy as np
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from i2s_flight.autopilot.base import (
    LANDED_ON_GROUND,
    LANDED_UNKNOWN,
    AutopilotError,
    ConnectionTimeout,
    NotConnected,
    NotReady,
    RecentTexts,
    StateTimeout,
    arm_until_accepted,
    at_takeoff_height,
    check_command,
    ready_check,
    wait_for_state,
)
from i2s_flight.autopilot.mavlink_checks import MessageGate
from i2s_flight.autopilot.mavlink_commands import Deadline, MavlinkCommands
from i2s_flight.autopilot.mavlink_dialect import (
    DIALECTS,
    Dialect,
    result_name,
)
from i2s_flight.autopilot.mavlink_receive import MavlinkReceiver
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
DEFAULT_ARDUPILOT_TAKEOFF_ALT_M = 2.5  # ArduCopter has no parameter for a GUIDED takeoff height


class MavlinkAutopilot(MavlinkReceiver, MavlinkCommands):
    """The :class:`~i2s_flight.autopilot.base.Autopilot` protocol over pymavlink.

    ``dialect``: ``"auto"`` (from HEARTBEAT.autopilot), ``"px4"`` or ``"ardupilot"``.
    We identify as ``source_system``/``source_component`` (MAVSDK's ground-station ids by
    default; a companion on the vehicle may use the vehicle's sysid and 191).

    ``signing``: a MAVLink 2 signing key (:mod:`i2s_flight.autopilot.signing`). With one,
    everything we send is signed and anything the autopilot sends unsigned, badly signed
    or replayed is dropped (counted in :attr:`signing_refused`, logged every 5 s at most).
    Sending has its own ``MAVLink`` object: the reader thread moves the receiving one's
    timestamp, which must never race the timestamp we sign with.

    ``clock``: what the waits run on (``Autopilot.clock``; default the wall).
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
        clock: TickClock | None = None,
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
        # What waits for a state run on (Autopilot.clock): the app's clock for the flight,
        # a frame clock on a deterministic lockstep SITL (i2s_flight.frame_clock).
        self.clock: TickClock = clock if clock is not None else WallClock()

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
        self._texts = RecentTexts()  # what it said since a command (mode changes)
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

    async def arm(self, timeout_s: float = 5.0) -> None:
        """Arm as a ground station does: first the mode to arm in (ArduPilot: GUIDED; PX4:
        out of LAND/RTL/OFFBOARD), then ARM, asked again while the answer is "not yet" (pre-arm
        checks still failing after a cold boot) until ``timeout_s``; the autopilot's own
        last text says why it refused."""
        dialect = self._require("arm")
        deadline = Deadline(timeout_s)
        if self._armed:
            return
        if dialect.arm_mode is not None and self._mode != dialect.arm_mode:
            await self._set_mode(dialect.arm_mode, deadline)
        elif self._mode in dialect.not_armable:
            await self._set_mode(dialect.hold_mode, deadline)
        await arm_until_accepted(
            lambda: self._command(m2.MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0),
            not_yet=frozenset(result_name(r) for r in dialect.arm_not_yet),
            left_s=deadline.left,
            reason=lambda: self._last_text,
            sleep=self.clock.sleep,
            timeout_s=timeout_s,
            logger=log,
        )
        await wait_for_state(
            self.telemetry,
            lambda t: t.armed,
            what="armed",
            timeout_s=deadline.left(),
            clock=self.clock,
        )

    async def disarm(self, timeout_s: float = 5.0) -> None:
        self._require("disarm")
        deadline = Deadline(timeout_s)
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
        3. NAV_TAKEOFF, 4. wait until the climb is over near the target, ``at_takeoff_height``
        (fails if it disarms)."""
        dialect = self._require("takeoff")
        deadline = Deadline(timeout_s)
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
        deadline = Deadline(timeout_s)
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
        await self._set_mode(dialect.hold_mode, Deadline(timeout_s))

    async def rtl(self, timeout_s: float = 5.0) -> None:
        self._require("rtl")
        deadline = Deadline(timeout_s)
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
        deadline = Deadline(timeout_s)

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
        vx, vy, vz = (float(v) for v in cmd.v_level_frd_m_s)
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
