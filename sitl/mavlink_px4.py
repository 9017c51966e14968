"""The autopilot endpoint: MAVLink 2 over UDP, looking like PX4 SITL (or ArduCopter).

Two links, as PX4 SITL opens them (``px4-rc.mavlink``): the API/offboard link sends
from ``api_local`` (14580) to ``api_remote`` (14540) and the ground-station link from
``gcs_local`` (18570) to ``gcs_remote`` (14550). Every port is offset by the instance
number (PX4 offsets all but the GCS remote port; the shim offsets that one too so that
parallel simulators never share a port). Each link has its own non-blocking socket
and its own pymavlink parser; the autopilot speaks first (HEARTBEAT to the remote
port) and then also answers every address it hears valid MAVLink from.

One :meth:`MavlinkEndpoint.service` call per physics tick:
1. Read every waiting datagram; parse it (a datagram never continues into the next:
   leftovers are counted as bad bytes); dispatch messages by type.
2. Commands (COMMAND_LONG / COMMAND_INT) go to a table of handlers; each gets one
   COMMAND_ACK from our sysid/compid to the sender, ``UNSUPPORTED`` when unknown.
3. Status texts from the commander go out as STATUSTEXT on both links.
4. HEARTBEAT at 1 Hz of *wall* time (clients time out on the wall clock).
5. Telemetry streams at their rates in *sim* time (SET_MESSAGE_INTERVAL per link).

Nothing that arrives can raise out of ``service``: bad bytes, bad packets, unknown
ids and handler errors are counted in :attr:`MavlinkEndpoint.stats`.

MAVLink 2 signing (:meth:`MavlinkEndpoint.configure_signing`, as PX4 with a key on its SD
card): everything sent is signed (link id 0 for the API link, 1 for the GCS link), and
every message that is unsigned, badly signed, replayed (a timestamp not newer than the
last seen for its ``(link_id, sysid, compid)``, one table for both links) or from a new
stream more than a minute behind our clock is dropped, except RADIO_STATUS/RADIO; they
count as ``signing_refused`` and ``signing_refused_<reason>``. SETUP_SIGNING (256) is
obeyed only when allowed (PX4 takes it only over USB): it sets, changes or (all-zero key
and timestamp) clears the key, never while armed, and is then itself subject to signing.
"""

from __future__ import annotations

import logging
import math
import socket
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as _common

from i2s_flight.autopilot.signing import (
    Refusal,
    RefusalLog,
    SignedLink,
    SigningKey,
    SigningKeyError,
    write_key_file,
)
from sitl.commander import Commander, CommandResult, NavMode, Severity
from sitl.dialects import CUSTOM_MODE_ENABLED, SAFETY_ARMED, Dialect, SetpointFrame, dialect_for
from sitl.params import ParamStore
from sitl.realism import HomeDrift
from sitl.vehicle import ControlTarget, VehicleState

log = logging.getLogger(__name__)

GRAVITY_M_S2 = 9.80665
EARTH_RADIUS_M = 6371000.0  # PX4's map projection radius
PEER_TIMEOUT_S = 10.0  # wall seconds; MAVSDK forgets a silent UDP peer after 10 s too
MAX_DATAGRAMS_PER_SERVICE = 256
SETPOINT_LIMIT = 1.0e5  # |position| m, |velocity| m/s, |acceleration| m/s^2 beyond this: rejected
HEARTBEAT_PERIOD_S = 1.0
RCVBUF_BYTES = (
    1 << 20
)  # bursts (parameter uploads, floods) wait for the next tick; the kernel may cap it

# MAV_CMD ids the endpoint handles.
CMD_NAV_RETURN_TO_LAUNCH = 20
CMD_NAV_LAND = 21
CMD_NAV_TAKEOFF = 22
CMD_DO_SET_MODE = 176
CMD_DO_REPOSITION = 192
CMD_COMPONENT_ARM_DISARM = 400
CMD_GET_MESSAGE_INTERVAL = 510
CMD_SET_MESSAGE_INTERVAL = 511
CMD_REQUEST_MESSAGE = 512
CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
MSG_SET_MODE = 11

# type_mask bits of SET_POSITION_TARGET_LOCAL_NED / SET_ATTITUDE_TARGET (set = ignore).
POS_BITS, VEL_BITS, ACC_BITS = 0x007, 0x038, 0x1C0
FORCE_SET, YAW_IGNORE, YAW_RATE_IGNORE = 0x200, 0x400, 0x800
ATT_ROLL_RATE_IGNORE, ATT_PITCH_RATE_IGNORE, ATT_YAW_RATE_IGNORE = 1, 2, 4
ATT_THROTTLE_IGNORE, ATT_ATTITUDE_IGNORE = 64, 128

# SYS_STATUS sensor bits (MAV_SYS_STATUS_SENSOR): what a healthy PX4 quad reports.
SENSORS_PRESENT = (
    0x1  # 3D gyro
    | 0x2  # 3D accel
    | 0x4  # 3D mag
    | 0x8  # absolute pressure
    | 0x20  # GPS
    | 0x400  # angular rate control
    | 0x800  # attitude stabilisation
    | 0x1000  # yaw position
    | 0x2000  # z/altitude control
    | 0x4000  # xy position control
    | 0x8000  # motor outputs
    | 0x200000  # AHRS
    | 0x2000000  # battery
)
SENSOR_PREARM_CHECK = 0x10000000

# Default stream rates in Hz of sim time. API link ~ PX4 "onboard" mode, GCS ~ "normal".
API_RATES_HZ: Mapping[str, float] = {
    "SYS_STATUS": 5.0,
    "EXTENDED_SYS_STATE": 5.0,
    "ATTITUDE": 30.0,
    "ATTITUDE_QUATERNION": 30.0,
    "LOCAL_POSITION_NED": 30.0,
    "GLOBAL_POSITION_INT": 30.0,
    "GPS_RAW_INT": 5.0,
    "HOME_POSITION": 0.5,
    "BATTERY_STATUS": 1.0,
    "SYSTEM_TIME": 1.0,
    "VFR_HUD": 4.0,
}
GCS_RATES_HZ: Mapping[str, float] = {
    "SYS_STATUS": 1.0,
    "EXTENDED_SYS_STATE": 1.0,
    "ATTITUDE": 15.0,
    "ATTITUDE_QUATERNION": 10.0,
    "LOCAL_POSITION_NED": 5.0,
    "GLOBAL_POSITION_INT": 5.0,
    "GPS_RAW_INT": 1.0,
    "HOME_POSITION": 0.5,
    "BATTERY_STATUS": 0.5,
    "SYSTEM_TIME": 1.0,
    "VFR_HUD": 4.0,
}


# ArduCopter's REQUEST_DATA_STREAM groups, for the messages the shim has (MAV_DATA_STREAM).
_GROUPS: Mapping[int, tuple[str, ...]] = {
    _common.MAV_DATA_STREAM_EXTENDED_STATUS: ("SYS_STATUS", "GPS_RAW_INT", "EXTENDED_SYS_STATE"),
    _common.MAV_DATA_STREAM_POSITION: ("LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"),
    _common.MAV_DATA_STREAM_EXTRA1: ("ATTITUDE",),
    _common.MAV_DATA_STREAM_EXTRA2: ("VFR_HUD",),
    _common.MAV_DATA_STREAM_EXTRA3: ("BATTERY_STATUS", "SYSTEM_TIME"),
}
DATA_STREAM_GROUPS: Mapping[int, tuple[str, ...]] = {
    _common.MAV_DATA_STREAM_ALL: tuple(name for names in _GROUPS.values() for name in names),
    **_GROUPS,
}


@dataclass(frozen=True)
class MavlinkPorts:
    """UDP ports of one simulated autopilot (PX4 SITL numbering)."""

    api_local: int = 14580
    api_remote: int = 14540
    gcs_local: int = 18570
    gcs_remote: int = 14550
    host: str = "127.0.0.1"

    @classmethod
    def for_instance(cls, n: int, host: str = "127.0.0.1") -> MavlinkPorts:
        """Instance ``n``: ``n`` added to every port (instance 1 -> 14581/14541/18571/14551)."""
        if not 0 <= n < 1000:
            raise ValueError(f"MavlinkPorts.for_instance: instance must be 0..999, got {n}")
        base = cls()
        return cls(
            base.api_local + n, base.api_remote + n, base.gcs_local + n, base.gcs_remote + n, host
        )

    @property
    def api_url(self) -> str:
        """What a client on this machine connects to for the API link (MAVSDK/pymavlink)."""
        return f"udpin://0.0.0.0:{self.api_remote}"


@dataclass(frozen=True)
class GeoRef:
    """Geodetic origin of the local NED frame (PX4 SITL's default home, Zurich)."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0

    def to_global(self, p_ned_m: np.ndarray) -> tuple[float, float, float]:
        n, e, d = (float(x) for x in p_ned_m)
        lat = self.lat_deg + math.degrees(n / EARTH_RADIUS_M)
        lon = self.lon_deg + math.degrees(
            e / (EARTH_RADIUS_M * math.cos(math.radians(self.lat_deg)))
        )
        return lat, lon, self.alt_m - d

    def to_local(self, lat_deg: float, lon_deg: float, alt_m: float) -> np.ndarray:
        n = math.radians(lat_deg - self.lat_deg) * EARTH_RADIUS_M
        e = (
            math.radians(lon_deg - self.lon_deg)
            * EARTH_RADIUS_M
            * math.cos(math.radians(self.lat_deg))
        )
        return np.array([n, e, self.alt_m - alt_m])


Addr = tuple[str, int]


class _Link:
    """One UDP socket, its parser/packer, its peers and its stream schedule."""

    def __init__(
        self,
        name: str,
        host: str,
        local_port: int,
        remote_port: int,
        dialect: Dialect,
        sysid: int,
        compid: int,
    ) -> None:
        self.name = name
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.setblocking(False)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)
            self.sock.bind((host, local_port))
        except OSError as e:
            self.sock.close()
            raise OSError(
                e.errno, f"MAVLink {name} link: cannot bind UDP {host}:{local_port}: {e.strerror}"
            ) from e
        self.default_peer: Addr = (host, remote_port)
        self.peers: dict[Addr, float] = {}
        self.mav = dialect.mavlink.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.mav.robust_parsing = True
        self._empty_expected = self.mav.expected_length
        self.intervals_s: dict[int, float] = {}  # msg id -> interval (sim s); inf = off
        self.next_t_s: dict[int, float] = {}
        self.signing: SignedLink | None = None

    def heard(self, addr: Addr, wall_s: float) -> None:
        self.peers[addr] = wall_s

    def targets(self, wall_s: float) -> list[Addr]:
        out = [self.default_peer]
        for addr, t in list(self.peers.items()):
            if wall_s - t > PEER_TIMEOUT_S:
                del self.peers[addr]
            elif addr != self.default_peer:
                out.append(addr)
        return out

    def reset_parser(self) -> int:
        """Drop a partial packet left at the end of a datagram; returns its length."""
        left = self.mav.buf_len()
        self.mav.buf = bytearray()
        self.mav.buf_index = 0
        self.mav.expected_length = self._empty_expected
        return int(left)


@dataclass
class _Command:
    link: _Link
    addr: Addr
    src_system: int
    src_component: int
    command: int
    params: tuple[float, float, float, float, float, float, float]
    frame: int | None  # COMMAND_INT only
    is_int: bool
    replies: list[Any] = field(default_factory=list)  # sent to the sender after the ACK


CommandHandler = Callable[[_Command], CommandResult | None]


class MavlinkEndpoint:
    """PX4-looking MAVLink endpoint over UDP. Not thread-safe: call from the sim loop only."""

    def __init__(
        self,
        commander: Commander,
        params: ParamStore,
        ports: MavlinkPorts,
        autopilot: str = "px4",
        sysid: int = 1,
        compid: int = 1,
        geo: GeoRef | None = None,
    ) -> None:
        self.commander = commander
        self.params = params
        self.ports = ports
        self.dialect = dialect_for(autopilot)
        self.sysid, self.compid = sysid, compid
        self.geo = geo or GeoRef()
        self.home_drift = HomeDrift(commander.realism)
        self.stats: Counter[str] = Counter()
        self._closed = False
        self.links: list[_Link] = []
        try:
            self.links.append(
                _Link(
                    "api",
                    ports.host,
                    ports.api_local,
                    ports.api_remote,
                    self.dialect,
                    sysid,
                    compid,
                )
            )
            self.links.append(
                _Link(
                    "gcs",
                    ports.host,
                    ports.gcs_local,
                    ports.gcs_remote,
                    self.dialect,
                    sysid,
                    compid,
                )
            )
        except OSError:
            self.close()
            raise
        self.mav = self.links[0].mav  # message constructors (``*_encode``) of the dialect
        self._m = self.dialect.mavlink
        self._defaults_hz: dict[str, Mapping[str, float]] = {
            "api": API_RATES_HZ,
            "gcs": GCS_RATES_HZ,
        }
        self._builders: dict[int, Callable[[], Any]] = {
            self._m.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            self._m.MAVLINK_MSG_ID_SYSTEM_TIME: self._system_time,
            self._m.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw_int,
            self._m.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            self._m.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_quaternion,
            self._m.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position_ned,
            self._m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_int,
            self._m.MAVLINK_MSG_ID_VFR_HUD: self._vfr_hud,
            self._m.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            self._m.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            self._m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            self._m.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            self._m.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
        }
        self._not_streamable = {
            self._m.MAVLINK_MSG_ID_HEARTBEAT,
            self._m.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
        }
        self._name_to_id = {
            name: getattr(self._m, f"MAVLINK_MSG_ID_{name}")
            for name in set(API_RATES_HZ) | set(GCS_RATES_HZ)
        }
        self._id_to_name = {i: name for name, i in self._name_to_id.items()}
        quiet = commander.realism.streams_only_when_asked  # ArduCopter: nothing unasked
        for link in self.links:
            for name, hz in self._defaults_hz[link.name].items():
                link.intervals_s[self._name_to_id[name]] = math.inf if quiet else 1.0 / hz
        self._handlers: dict[str, Callable[[_Link, Addr, Any], None]] = {
            "COMMAND_LONG": self._on_command_long,
            "COMMAND_INT": self._on_command_int,
            "SET_MODE": self._on_set_mode,
            "PARAM_REQUEST_LIST": self._on_param_request_list,
            "PARAM_REQUEST_READ": self._on_param_request_read,
            "PARAM_SET": self._on_param_set,
            "SET_POSITION_TARGET_LOCAL_NED": self._on_set_position_target_local_ned,
            "SET_ATTITUDE_TARGET": self._on_set_attitude_target,
            "PING": self._on_ping,
            "REQUEST_DATA_STREAM": self._on_request_data_stream,
            "MISSION_REQUEST_LIST": self._on_mission_request_list,
            "MISSION_CLEAR_ALL": self._on_mission_clear_all,
            "MISSION_COUNT": self._on_mission_count,
        }
        self._commands: dict[int, CommandHandler] = {
            CMD_COMPONENT_ARM_DISARM: self._cmd_arm_disarm,
            CMD_NAV_TAKEOFF: self._cmd_takeoff,
            CMD_NAV_LAND: self._cmd_land,
            CMD_NAV_RETURN_TO_LAUNCH: self._cmd_rtl,
            CMD_DO_SET_MODE: self._cmd_set_mode,
            CMD_DO_REPOSITION: self._cmd_reposition,
            CMD_REQUEST_MESSAGE: self._cmd_request_message,
            CMD_REQUEST_AUTOPILOT_CAPABILITIES: self._cmd_request_capabilities,
            CMD_SET_MESSAGE_INTERVAL: self._cmd_set_message_interval,
            CMD_GET_MESSAGE_INTERVAL: self._cmd_get_message_interval,
        }
        self._t_s = 0.0
        self._wall_s = 0.0
        self._state: VehicleState | None = None
        self._next_heartbeat_wall_s = -math.inf
        self._unix0_s = time.time()
        self._armed_time_s = 0.0
        self._last_t_s: float | None = None
        self._statustext_id = 0
        self._said_wall_s: dict[str, float] = {}
        self._errors_logged = 0
        self._handlers["SETUP_SIGNING"] = self._on_setup_signing
        # Test-only: while set, no LOCAL_POSITION_NED leaves (streamed, synced, resent or
        # requested) and everything else, HEARTBEAT included, goes on: an estimator that
        # stopped publishing on a live link (the runtime must hold on it).
        self.freeze_local_position = False
        self.signing_key: SigningKey | None = None
        self._allow_setup_signing = False
        self._key_store: Path | None = None
        self._signing_streams: dict[tuple[int, int, int], int] = {}  # shared by both links
        self._refusal_log = RefusalLog(log, f"SITL MAVLink (port {ports.api_local})")

    # --- signing ---------------------------------------------------------------------------------
    def configure_signing(
        self,
        key: SigningKey | None,
        *,
        allow_setup_signing: bool = False,
        key_store: Path | None = None,
    ) -> None:
        """Sign and check with ``key`` (None: signing off). ``allow_setup_signing``: obey
        SETUP_SIGNING; a key it sets is written to ``key_store`` (0600) if given."""
        self._allow_setup_signing = allow_setup_signing
        self._key_store = key_store
        self._set_key(key)

    def _set_key(self, key: SigningKey | None) -> None:
        self.signing_key = key
        for link_id, link in enumerate(self.links):
            if key is None:
                if link.signing is not None:
                    link.signing.disable()
                link.signing = None
                continue
            link.signing = SignedLink(
                link.mav,
                key.with_link_id(link_id),
                stream_timestamps=self._signing_streams,
                on_refusal=self._on_refusal,
            )
        if key is not None:
            log.info("MAVLink signing on: key %s (%s)", key.fingerprint, key.source)

    def _on_refusal(self, refusal: Refusal) -> None:
        self.stats["signing_refused"] += 1
        self.stats[f"signing_refused_{refusal.reason}"] += 1
        self._refusal_log(refusal)

    def _on_setup_signing(self, link: _Link, addr: Addr, m: Any) -> None:
        if not self._for_us(m):
            return
        if not self._allow_setup_signing:
            self.stats["setup_signing_ignored"] += 1  # PX4: ignored on every link but USB
            log.warning("SETUP_SIGNING from %s ignored (not allowed: --allow-setup-signing)", addr)
            return
        if self.commander.armed:
            self.stats["setup_signing_ignored"] += 1
            self.send_status_text(Severity.WARNING, "Signing: key not changed while armed")
            return
        secret = bytes(m.secret_key)
        if not any(secret) and m.initial_timestamp == 0:
            self._set_key(None)
            self.stats["setup_signing_disabled"] += 1
            self.send_status_text(Severity.INFO, "Signing: disabled")
            return
        src = f"SETUP_SIGNING from {m.get_srcSystem()}/{m.get_srcComponent()}"
        try:
            key = SigningKey(secret, src)
            if self._key_store is not None:
                write_key_file(self._key_store, secret, overwrite=True)
        except SigningKeyError as e:
            self.stats["setup_signing_ignored"] += 1
            self.send_status_text(Severity.WARNING, f"Signing: {e}")
            return
        self._set_key(key)
        for other in self.links:  # the sender's initial timestamp, if ahead of our clock
            other.mav.signing.timestamp = max(other.mav.signing.timestamp, int(m.initial_timestamp))
        self.stats["setup_signing_set"] += 1
        self.send_status_text(Severity.INFO, f"Signing: key {key.fingerprint} set")

    # --- the tick ------------------------------------------------------------------------------
    def service(self, t_sim_s: float, wall_s: float, state: VehicleState) -> None:
        """Non-blocking: read and answer, then send what is due. Never raises on input."""
        if self._closed:
            return
        if self._last_t_s is not None and self.commander.armed:
            self._armed_time_s += max(0.0, t_sim_s - self._last_t_s)
        self._last_t_s = t_sim_s
        self._t_s, self._wall_s, self._state = t_sim_s, wall_s, state
        for link in self.links:
            self._guard(self._receive, link)
        self._guard(self._flush_status_texts)
        if wall_s >= self._next_heartbeat_wall_s:
            behind = wall_s - self._next_heartbeat_wall_s > HEARTBEAT_PERIOD_S
            self._next_heartbeat_wall_s = (
                wall_s if behind else self._next_heartbeat_wall_s
            ) + HEARTBEAT_PERIOD_S
            for link in self.links:
                if link.signing is not None:
                    link.signing.tick()  # our timestamp follows the wall clock
                self._guard(self._send, link, self._heartbeat())
            self._refusal_log.flush()
        for link in self.links:
            self._guard(self._stream, link)

    def sync(self, t_sim_s: float, wall_s: float, state: VehicleState) -> None:
        """Deterministic lockstep: the vehicle's state at ``t_sim_s`` on the API link,
        HEARTBEAT first and LOCAL_POSITION_NED (whose stamp the client waits for) last.

        Sent just before each camera frame, while the simulator waits for that frame's
        acknowledgement: a client that has read up to this stamp knows the vehicle's
        whole state at the frame, whatever the wall clock did in between."""
        if self._closed:
            return
        self._t_s, self._wall_s, self._state = t_sim_s, wall_s, state
        api = self.links[0]
        for build in (
            self._heartbeat,
            self._extended_sys_state,
            self._attitude_quaternion,
            self._attitude,
            self._local_position_ned,
        ):
            self._guard(self._send, api, build())

    def resend_streams(self) -> None:
        """Every streamed message once more on every link, at the current (frozen) time:
        while a deterministic lockstep frame waits, sim-time streams would fall silent,
        and clients judge freshness on the wall clock."""
        if self._closed or self._state is None:
            return
        for link in self.links:
            for msg_id, interval in link.intervals_s.items():
                if math.isfinite(interval):
                    self._guard(self._send, link, self._builders[msg_id]())

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for link in self.links:
            link.sock.close()

    def __enter__(self) -> MavlinkEndpoint:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _guard(self, fn: Callable[..., None], *args: Any) -> None:
        try:
            fn(*args)
        except Exception:  # input must never stop the simulator: count and log (rate-limited)
            self.stats["internal_errors"] += 1
            if self._errors_logged < 20:
                self._errors_logged += 1
                log.exception("MAVLink endpoint: error in %s", getattr(fn, "__name__", fn))

    # --- receive -------------------------------------------------------------------------------
    def _receive(self, link: _Link) -> None:
        for _ in range(MAX_DATAGRAMS_PER_SERVICE):
            try:
                data, addr = link.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:  # e.g. ECONNREFUSED from an ICMP port-unreachable: consumed, go on
                self.stats["rx_errors"] += 1
                continue
            self.stats["rx_datagrams"] += 1
            self.stats["rx_bytes"] += len(data)
            try:
                msgs = link.mav.parse_buffer(data) or []
            except Exception:
                self.stats["parse_errors"] += 1
                msgs = []
            left = link.reset_parser()
            if left:
                self.stats["bad_bytes"] += left
                self.stats["truncated_packets"] += 1
            for msg in msgs:
                self._dispatch(link, addr, msg)

    def _dispatch(self, link: _Link, addr: Addr, msg: Any) -> None:
        mtype = msg.get_type()
        if mtype == "BAD_DATA":
            if getattr(msg, "reason", "") == "Invalid signature":
                return  # refused for its signature: counted in _on_refusal
            self.stats["bad_packets"] += 1
            self.stats["bad_bytes"] += len(getattr(msg, "data", b""))
            return
        if mtype.startswith("UNKNOWN_"):
            self.stats["unknown_packets"] += 1
            return
        self.stats["rx_packets"] += 1
        self.stats[f"rx_{mtype}"] += 1
        link.heard(addr, self._wall_s)
        handler = self._handlers.get(mtype)
        if handler is None:
            return
        try:
            handler(link, addr, msg)
        except Exception:
            self.stats["handler_errors"] += 1
            if self._errors_logged < 20:
                self._errors_logged += 1
                log.exception("MAVLink endpoint: %s handler failed on %s", mtype, msg)

    def _for_us(self, msg: Any, component: bool = True) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0) if component else 0
        return ts in (0, self.sysid) and tc in (0, self.compid)

    # --- send ------------------------------------------------------------------------------------
    def _send(self, link: _Link, msg: Any, addr: Addr | None = None) -> None:
        if (
            self.freeze_local_position
            and msg.get_msgId() == self._m.MAVLINK_MSG_ID_LOCAL_POSITION_NED
        ):
            self.stats["local_position_frozen"] += 1
            return
        buf = msg.pack(link.mav)
        link.mav.seq = (link.mav.seq + 1) % 256
        for target in [addr] if addr is not None else link.targets(self._wall_s):
            try:
                link.sock.sendto(buf, target)
            except OSError:
                self.stats["tx_errors"] += 1
                continue
            self.stats["tx_packets"] += 1

    def _send_all(self, msg: Any) -> None:
        for link in self.links:
            self._send(link, msg)

    def _stream(self, link: _Link) -> None:
        t = self._t_s
        for msg_id, interval in link.intervals_s.items():
            if not math.isfinite(interval):
                continue
            due = link.next_t_s.get(msg_id, -math.inf)
            if t + 1e-9 < due:
                continue
            link.next_t_s[msg_id] = t + interval if t - due > interval else due + interval
            if msg_id in self._withheld():
                continue
            self._send(link, self._builders[msg_id]())

    def _withheld(self) -> frozenset[int]:
        """ArduCopter sends no position until its EKF has aligned (about 41 s after a cold
        boot on the real one; sitl/realism.py): the streams leave them out until then.
        (Deterministic lockstep's per-frame sync still sends them: it is the clock.)"""
        if self.dialect.name != "ardupilot" or self.commander.prearm_passed(self._t_s):
            return frozenset()
        m = self._m
        return frozenset(
            {m.MAVLINK_MSG_ID_LOCAL_POSITION_NED, m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT}
        )

    def _flush_status_texts(self) -> None:
        q = self.commander.status_texts
        while q:
            severity, text = q.popleft()
            self.send_status_text(severity, text)

    def send_status_text(self, severity: Severity, text: str) -> None:
        """STATUSTEXT on both links; texts over 50 characters go in MAVLink 2 chunks."""
        data = text.encode("ascii", errors="replace")
        chunks = [data[i : i + 50] for i in range(0, max(len(data), 1), 50)]
        text_id = 0
        if len(chunks) > 1:
            self._statustext_id = self._statustext_id % 65535 + 1
            text_id = self._statustext_id
        for seq, chunk in enumerate(chunks):
            self._send_all(self.mav.statustext_encode(int(severity), chunk, text_id, seq))
        log.debug("STATUSTEXT %s: %s", severity.name, text)

    def _ack(self, cmd: _Command, result: CommandResult) -> None:
        self.stats[f"ack_{result.name}"] += 1
        msg = self.mav.command_ack_encode(
            cmd.command, int(result), 0, 0, cmd.src_system, cmd.src_component
        )
        self._send(cmd.link, msg, cmd.addr)

    # --- telemetry builders ---------------------------------------------------------------------------
    @property
    def _st(self) -> VehicleState:
        assert self._state is not None, "service() has not run yet"
        return self._state

    def _boot_ms(self) -> int:
        return int(self._t_s * 1000.0) & 0xFFFFFFFF

    def _heartbeat(self) -> Any:
        c = self.commander
        base = (
            CUSTOM_MODE_ENABLED
            | self.dialect.modes.base_flags(c.mode)
            | (SAFETY_ARMED if c.armed else 0)
        )
        m = self._m
        if c.crashed:
            status = m.MAV_STATE_EMERGENCY
        elif c.failsafe:
            status = m.MAV_STATE_CRITICAL
        else:
            status = m.MAV_STATE_ACTIVE if c.armed else m.MAV_STATE_STANDBY
        return self.mav.heartbeat_encode(
            m.MAV_TYPE_QUADROTOR,
            self.dialect.mav_autopilot,
            base,
            self.dialect.modes.encode(c.mode),
            status,
            3,
        )

    def _battery_remaining(self) -> int:
        return int(max(0.0, 100.0 - 100.0 * self._armed_time_s / 1200.0))

    def _sys_status(self) -> Any:
        ready = not self.commander.crashed and self.commander.prearm_passed(self._t_s)
        health = SENSORS_PRESENT | (SENSOR_PREARM_CHECK if ready else 0)
        # PX4 reports its pre-arm check only in ``health``; ArduPilot in all three masks.
        present = SENSORS_PRESENT | (SENSOR_PREARM_CHECK if self.dialect.name == "ardupilot" else 0)
        return self.mav.sys_status_encode(
            present, present, health, 200, 16200, -1, self._battery_remaining(), 0, 0, 0, 0, 0, 0
        )

    def _system_time(self) -> Any:
        return self.mav.system_time_encode(int((self._unix0_s + self._t_s) * 1e6), self._boot_ms())

    def _gps_raw_int(self) -> Any:
        st = self._st
        lat, lon, alt = self.geo.to_global(st.p_ned_m)
        v = st.v_ned_m_s
        speed = math.hypot(v[0], v[1])
        cog = (math.degrees(math.atan2(v[1], v[0])) % 360.0) if speed > 0.1 else 0.0
        return self.mav.gps_raw_int_encode(
            int(self._t_s * 1e6),
            3,  # GPS_FIX_TYPE_3D_FIX
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(alt * 1000)),
            80,
            120,
            min(int(speed * 100), 65534),
            int(cog * 100) % 36000,
            12,
        )

    def _attitude(self) -> Any:
        st = self._st
        roll, pitch, yaw = st.euler_rad
        w = st.w_frd_rad_s
        return self.mav.attitude_encode(
            self._boot_ms(), roll, pitch, yaw, float(w[0]), float(w[1]), float(w[2])
        )

    def _attitude_quaternion(self) -> Any:
        st = self._st
        q = [float(x) for x in st.q_ned_frd]
        w = st.w_frd_rad_s
        return self.mav.attitude_quaternion_encode(
            self._boot_ms(),
            q[0],
            q[1],
            q[2],
            q[3],
            float(w[0]),
            float(w[1]),
            float(w[2]),
            [0.0, 0.0, 0.0, 0.0],
        )

    def _local_position_ned(self) -> Any:
        st = self._st
        p, v = st.p_ned_m, st.v_ned_m_s
        return self.mav.local_position_ned_encode(
            self._boot_ms(),
            float(p[0]),
            float(p[1]),
            float(p[2]),
            float(v[0]),
            float(v[1]),
            float(v[2]),
        )

    def _global_position_int(self) -> Any:
        st = self._st
        lat, lon, alt = self.geo.to_global(st.p_ned_m)
        rel = float(self.commander.home_p_ned_m[2] - st.p_ned_m[2])
        v = st.v_ned_m_s
        hdg = int(round(math.degrees(st.yaw_rad) % 360.0 * 100.0)) % 36000
        return self.mav.global_position_int_encode(
            self._boot_ms(),
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(alt * 1000)),
            int(round(rel * 1000)),
            _i16(v[0] * 100),
            _i16(v[1] * 100),
            _i16(v[2] * 100),
            hdg,
        )

    def _vfr_hud(self) -> Any:
        st = self._st
        v = st.v_ned_m_s
        speed = math.hypot(v[0], v[1])
        _, _, alt = self.geo.to_global(st.p_ned_m)
        # Throttle from the specific force, scaled so that hover reads ~40 % (approximate).
        f = float(np.linalg.norm(st.a_ned_m_s2 - np.array([0.0, 0.0, GRAVITY_M_S2])))
        throttle = int(min(100.0, 40.0 * f / GRAVITY_M_S2)) if self.commander.armed else 0
        heading = int(math.degrees(st.yaw_rad) % 360.0)
        return self.mav.vfr_hud_encode(speed, speed, heading, throttle, alt, -float(v[2]))

    def _battery_status(self) -> Any:
        cells = [4050, 4050, 4050, 4050] + [65535] * 6
        return self.mav.battery_status_encode(
            0, 1, 1, 32767, cells, -1, -1, -1, self._battery_remaining(), 0, 1
        )

    def _home_position(self) -> Any:
        # PX4 moves the home it reports after take-off (sitl/realism.py, COM_HOME_EN); the
        # commander keeps its own for RTL and take-off.
        cmd = self.commander
        home = cmd.home_p_ned_m.copy()
        home[2] += self.home_drift.update(self._t_s, cmd.t_armed_s, cmd.armed and not cmd.landed)
        lat, lon, alt = self.geo.to_global(home)
        h = 0.5 * self.commander.home_yaw_rad
        return self.mav.home_position_encode(
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(alt * 1000)),
            float(home[0]),
            float(home[1]),
            float(home[2]),
            [math.cos(h), 0.0, 0.0, math.sin(h)],
            0.0,
            0.0,
            0.0,
            int(self._t_s * 1e6),
        )

    def _extended_sys_state(self) -> Any:
        return self.mav.extended_sys_state_encode(0, int(self.commander.landed_state))

    def _autopilot_version(self) -> Any:
        uid = (0x4932_5346 << 32) | (self.ports.api_local << 8) | self.sysid
        return self.mav.autopilot_version_encode(
            self.dialect.capabilities,
            self.dialect.flight_sw_version,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            uid,
        )

    # --- message handlers ---------------------------------------------------------------------------------
    def _on_command_long(self, link: _Link, addr: Addr, m: Any) -> None:
        if not self._for_us(m):
            return
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self._command(
            _Command(
                link, addr, m.get_srcSystem(), m.get_srcComponent(), m.command, params, None, False
            )
        )

    def _on_command_int(self, link: _Link, addr: Addr, m: Any) -> None:
        if not self._for_us(m):
            return
        params = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
        self._command(
            _Command(
                link,
                addr,
                m.get_srcSystem(),
                m.get_srcComponent(),
                m.command,
                params,
                m.frame,
                True,
            )
        )

    def _command(self, cmd: _Command) -> None:
        handler = self._commands.get(cmd.command)
        if handler is None:
            self.stats["cmd_unsupported"] += 1
            self._ack(cmd, CommandResult.UNSUPPORTED)
            return
        self.stats[f"cmd_{cmd.command}"] += 1
        result = handler(cmd)
        if result is not None:
            self._ack(cmd, result)
        for reply in cmd.replies:
            self._send(cmd.link, reply, cmd.addr)

    def _on_set_mode(self, link: _Link, addr: Addr, m: Any) -> None:
        if not self._for_us(m, component=False):
            return
        mode = (
            self.dialect.modes.decode_custom(m.custom_mode)
            if m.base_mode & CUSTOM_MODE_ENABLED
            else None
        )
        result = self._set_mode(mode, f"custom_mode {m.custom_mode:#x}")
        if self.dialect.ack_set_mode_message:
            cmd = _Command(
                link,
                addr,
                m.get_srcSystem(),
                m.get_srcComponent(),
                MSG_SET_MODE,
                (0.0,) * 7,
                None,
                False,
            )
            self._ack(cmd, result)

    def _on_request_data_stream(self, link: _Link, addr: Addr, m: Any) -> None:
        """ArduPilot's stream groups (GCS_MAVLink): ``req_stream_id`` 0 is every group,
        at ``req_message_rate`` Hz (0 or ``start_stop`` 0: off). PX4 ignores it."""
        if self.dialect.name != "ardupilot" or not self._for_us(m):
            return
        names = DATA_STREAM_GROUPS.get(int(m.req_stream_id))
        if names is None:
            return
        rate_hz = float(m.req_message_rate)
        on = bool(m.start_stop) and rate_hz > 0
        for name in names:
            msg_id = self._name_to_id[name]
            link.intervals_s[msg_id] = 1.0 / rate_hz if on else math.inf
            link.next_t_s[msg_id] = self._t_s

    def _on_ping(self, link: _Link, addr: Addr, m: Any) -> None:
        if m.target_system != 0 or m.target_component != 0:
            return  # a reply to someone's ping, not a request
        self._send(
            link,
            self.mav.ping_encode(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent()),
            addr,
        )

    def _on_mission_request_list(self, link: _Link, addr: Addr, m: Any) -> None:
        if self._for_us(m):
            msg = self.mav.mission_count_encode(
                m.get_srcSystem(), m.get_srcComponent(), 0, m.mission_type
            )
            self._send(link, msg, addr)

    def _on_mission_clear_all(self, link: _Link, addr: Addr, m: Any) -> None:
        if self._for_us(m):
            msg = self.mav.mission_ack_encode(
                m.get_srcSystem(), m.get_srcComponent(), 0, m.mission_type
            )
            self._send(link, msg, addr)

    def _on_mission_count(self, link: _Link, addr: Addr, m: Any) -> None:
        if self._for_us(m):  # missions are not simulated
            msg = self.mav.mission_ack_encode(
                m.get_srcSystem(),
                m.get_srcComponent(),
                self._m.MAV_MISSION_UNSUPPORTED,
                m.mission_type,
            )
            self._send(link, msg, addr)

    # --- parameters ---------------------------------------------------------------------------------------------
    def _param_value(self, name: str) -> Any:
        spec = self.params.spec(name)
        return self.mav.param_value_encode(
            name.encode("ascii"),
            self.params.wire_value(name, self.dialect.param_bytewise),
            int(spec.type),
            len(self.params),
            self.params.index_of(name),
        )

    def _on_param_request_list(self, link: _Link, addr: Addr, m: Any) -> None:
        if not self._for_us(m):
            return
        for name, _ in self.params.items():
            self._send(link, self._param_value(name), addr)

    def _on_param_request_read(self, link: _Link, addr: Addr, m: Any) -> None:
        if not self._for_us(m):
            return
        if m.param_index >= 0:
            if m.param_index >= len(self.params):
                self.stats["param_unknown"] += 1
                return
            name = self.params.name_at(m.param_index)
        else:
            name = _text(m.param_id)
            if name not in self.params:
                self.stats["param_unknown"] += 1
                return
        self._send(link, self._param_value(name), addr)

    def _on_param_set(self, link: _Link, addr: Addr, m: Any) -> None:
        if not self._for_us(m):
            return
        name = _text(m.param_id)
        if name not in self.params:
            self.stats["param_set_rejected"] += 1
            self.send_status_text(Severity.WARNING, f"Parameter {name!r} unknown")
            return
        problem = None
        try:
            value = self.params.from_wire(
                name, m.param_value, m.param_type, self.dialect.param_bytewise
            )
            self.params.set(name, value)
            self.stats["param_set"] += 1
        except ValueError as e:
            self.stats["param_set_rejected"] += 1
            problem = str(e)
        self._send(link, self._param_value(name), addr)  # the value now in force
        if problem is not None:
            self.send_status_text(Severity.WARNING, problem)

    # --- offboard setpoints ------------------------------------------------------------------------------------------
    def _reject_setpoint(self, key: str, why: str) -> None:
        """Count a refused setpoint; say why (each reason at most every 5 s of wall time)."""
        self.stats["setpoints_rejected"] += 1
        self.stats[f"setpoints_rejected_{key}"] += 1
        if self._wall_s - self._said_wall_s.get(key, -math.inf) >= 5.0:
            self._said_wall_s[key] = self._wall_s
            self.send_status_text(Severity.WARNING, f"Setpoint rejected: {why}")

    def _on_set_position_target_local_ned(self, link: _Link, addr: Addr, m: Any) -> None:
        if not self._for_us(m):
            return
        d = self.dialect
        frame = d.frames.get(m.coordinate_frame)
        if frame is None:
            self._reject_setpoint("frame", f"frame {m.coordinate_frame} unsupported")
            return
        mask = int(m.type_mask)
        if mask & FORCE_SET:
            self._reject_setpoint("force", "force not supported")
            return
        pos, vel, acc = mask & POS_BITS, (mask & VEL_BITS) >> 3, (mask & ACC_BITS) >> 6
        if d.velocity_all_or_nothing and vel not in (0, 7):
            self._reject_setpoint("mask", f"partial velocity mask {mask:#x}")
            return
        if d.mask_group_any_bit:
            pos, vel, acc = (7 if pos else 0), (7 if vel else 0), (7 if acc else 0)
        if pos == vel == acc == 7:
            self._reject_setpoint("mask", f"nothing used in mask {mask:#x}")
            return
        p = _masked((m.x, m.y, m.z), pos)
        v = _masked((m.vx, m.vy, m.vz), vel)
        a = _masked((m.afx, m.afy, m.afz), acc)
        for vec, bits in ((p, pos), (v, vel), (a, acc)):
            used = [(bits >> i) & 1 == 0 for i in range(3)]
            if not np.all(np.abs(vec[used]) <= SETPOINT_LIMIT):  # also false for NaN
                self._reject_setpoint("value", "non-finite or absurd value")
                return
        yaw = math.nan if mask & YAW_IGNORE else float(m.yaw)
        yaw_rate = math.nan if mask & YAW_RATE_IGNORE else float(m.yaw_rate)
        if (not mask & YAW_IGNORE and not math.isfinite(yaw)) or (
            not mask & YAW_RATE_IGNORE and not math.isfinite(yaw_rate)
        ):
            self._reject_setpoint("value", "non-finite yaw")
            return
        target = _to_ned(frame, p, v, a, yaw, yaw_rate, self._st)
        self.stats["setpoints"] += 1
        self.commander.offboard_setpoint(self._t_s, target)

    def _on_set_attitude_target(self, link: _Link, addr: Addr, m: Any) -> None:
        if not self._for_us(m):
            return
        mask = int(m.type_mask)
        thrust = math.nan if mask & ATT_THROTTLE_IGNORE else float(m.thrust)
        w = np.array(
            [
                math.nan if mask & ATT_ROLL_RATE_IGNORE else m.body_roll_rate,
                math.nan if mask & ATT_PITCH_RATE_IGNORE else m.body_pitch_rate,
                math.nan if mask & ATT_YAW_RATE_IGNORE else m.body_yaw_rate,
            ],
            dtype=np.float64,
        )
        # NaN marks an ignored rate: a used one that is NaN (or inf) is refused, not taken as 0.
        used = [
            not mask & b for b in (ATT_ROLL_RATE_IGNORE, ATT_PITCH_RATE_IGNORE, ATT_YAW_RATE_IGNORE)
        ]
        thrust_ok = bool(mask & ATT_THROTTLE_IGNORE) or 0.0 <= thrust <= 1.0
        if not thrust_ok or not np.all(np.isfinite(w[used])):
            self._reject_setpoint("attitude", "attitude thrust/rates invalid")
            return
        if mask & ATT_ATTITUDE_IGNORE:
            self.stats["setpoints"] += 1
            self.commander.offboard_setpoint(self._t_s, ControlTarget.rates(w, thrust))
            return
        q = np.array(m.q, dtype=np.float64)
        if not (np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5):
            self._reject_setpoint("attitude", "attitude quaternion invalid")
            return
        self.stats["setpoints"] += 1  # counted once accepted (a bad q was counted both ways)
        self.commander.offboard_attitude(self._t_s, q, thrust, np.nan_to_num(w))

    # --- commands -------------------------------------------------------------------------------------------------------
    def _cmd_arm_disarm(self, cmd: _Command) -> CommandResult:
        p1, p2 = cmd.params[0], cmd.params[1]
        force = math.isfinite(p2) and any(
            abs(p2 - magic) < 0.5 for magic in self.dialect.force_magic
        )
        if p1 == 1.0:
            return self.commander.arm(self._t_s, self._st, force)
        if p1 == 0.0:
            return self.commander.disarm(self._t_s, self._st, force)
        return CommandResult.DENIED

    def _cmd_takeoff(self, cmd: _Command) -> CommandResult:
        home_amsl = self.geo.to_global(self.commander.home_p_ned_m)[2]
        alt = self.dialect.takeoff_alt_m(cmd.params[6], home_amsl)
        return self.commander.takeoff(self._t_s, self._st, alt)

    def _cmd_land(self, cmd: _Command) -> CommandResult:
        return self.commander.land(self._t_s, self._st)

    def _cmd_rtl(self, cmd: _Command) -> CommandResult:
        return self.commander.rtl(self._t_s, self._st)

    def _cmd_set_mode(self, cmd: _Command) -> CommandResult:
        p1, p2, p3 = cmd.params[0], cmd.params[1], cmd.params[2]
        if not (math.isfinite(p1) and int(p1) & CUSTOM_MODE_ENABLED):
            self.send_status_text(Severity.WARNING, "DO_SET_MODE: only custom modes are supported")
            return CommandResult.DENIED
        main = int(p2) if math.isfinite(p2) else 0
        sub = int(p3) if math.isfinite(p3) else 0
        return self._set_mode(
            self.dialect.modes.decode(main, sub), self.dialect.modes.label(main, sub)
        )

    def _set_mode(self, mode: NavMode | None, label: str) -> CommandResult:
        if mode is None:
            self.send_status_text(
                Severity.WARNING, f"Mode {label} is not supported by the simulator"
            )
            return CommandResult.DENIED
        return self.commander.set_mode(self._t_s, mode, self._st)

    def _cmd_reposition(self, cmd: _Command) -> CommandResult:
        speed, _flags, _, yaw_deg, lat, lon, alt = cmd.params
        if cmd.is_int:
            lat, lon = lat * 1e-7, lon * 1e-7
        st = self._st
        cur_lat, cur_lon, cur_alt = self.geo.to_global(st.p_ned_m)
        relative = cmd.frame in (
            self._m.MAV_FRAME_GLOBAL_RELATIVE_ALT,
            self._m.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT,
        )
        if math.isfinite(alt) and relative:
            alt += self.geo.to_global(self.commander.home_p_ned_m)[2]
        if not (math.isfinite(lat) and math.isfinite(lon)) or (lat == 0.0 and lon == 0.0):
            lat, lon = cur_lat, cur_lon  # PX4: no position given, keep the current one
        if abs(lat) > 90.0 or abs(lon) > 180.0:
            return CommandResult.DENIED
        if not math.isfinite(alt):
            alt = cur_alt
        p = self.geo.to_local(lat, lon, alt)
        yaw = math.radians(yaw_deg) if math.isfinite(yaw_deg) else math.nan
        return self.commander.goto(
            self._t_s, p, yaw, speed if math.isfinite(speed) and speed > 0 else None
        )

    def _cmd_request_message(self, cmd: _Command) -> CommandResult:
        p1 = cmd.params[0]
        builder = self._builders.get(int(p1)) if math.isfinite(p1) else None
        if builder is None:
            return CommandResult.DENIED
        cmd.replies.append(builder())
        return CommandResult.ACCEPTED

    def _cmd_request_capabilities(self, cmd: _Command) -> CommandResult:
        cmd.replies.append(self._autopilot_version())
        return CommandResult.ACCEPTED

    def _cmd_set_message_interval(self, cmd: _Command) -> CommandResult:
        p1, p2 = cmd.params[0], cmd.params[1]
        if not (math.isfinite(p1) and math.isfinite(p2)):
            return CommandResult.DENIED
        msg_id, interval_us = int(p1), float(p2)
        if msg_id not in self._builders or msg_id in self._not_streamable:
            return CommandResult.DENIED
        link = cmd.link
        if interval_us < 0:
            link.intervals_s[msg_id] = math.inf
        elif interval_us == 0:
            hz = self._defaults_hz[link.name].get(self._id_to_name.get(msg_id, ""))
            link.intervals_s[msg_id] = 1.0 / hz if hz else math.inf
        else:
            link.intervals_s[msg_id] = interval_us * 1e-6
        link.next_t_s[msg_id] = self._t_s
        return CommandResult.ACCEPTED

    def _cmd_get_message_interval(self, cmd: _Command) -> CommandResult:
        p1 = cmd.params[0]
        if not math.isfinite(p1) or int(p1) not in self._builders:
            return CommandResult.DENIED
        msg_id = int(p1)
        interval = cmd.link.intervals_s.get(msg_id, math.inf)
        interval_us = -1 if not math.isfinite(interval) else int(interval * 1e6)
        cmd.replies.append(self.mav.message_interval_encode(msg_id, interval_us))
        return CommandResult.ACCEPTED


def _i16(x: float) -> int:
    return int(max(-32767, min(32767, round(float(x)))))


def _text(v: Any) -> str:
    if isinstance(v, bytes):
        v = v.decode("ascii", errors="replace")
    return str(v).split("\x00", 1)[0]


def _masked(values: tuple[float, float, float], ignore_bits: int) -> np.ndarray:
    return np.array([math.nan if (ignore_bits >> i) & 1 else float(values[i]) for i in range(3)])


def _to_ned(
    frame: SetpointFrame,
    p: np.ndarray,
    v: np.ndarray,
    a: np.ndarray,
    yaw: float,
    yaw_rate: float,
    st: VehicleState,
) -> ControlTarget:
    """Rotate body-frame fields by the current yaw only (z stays down) and add offsets."""
    yaw_now = st.yaw_rad
    c, s = math.cos(yaw_now), math.sin(yaw_now)

    def rot(x: np.ndarray) -> np.ndarray:
        return np.array([c * x[0] - s * x[1], s * x[0] + c * x[1], x[2]])

    if frame.rotate_by_yaw:
        v, a = rot(v), rot(a)
        if frame.position_offset:
            p = rot(p)
    if frame.position_offset:
        p = p + st.p_ned_m
    if frame.yaw_relative and math.isfinite(yaw):
        yaw = yaw + yaw_now
    if math.isfinite(yaw):
        yaw = math.remainder(yaw, 2.0 * math.pi)
    return ControlTarget(
        mode="setpoint", p_ned_m=p, v_ned_m_s=v, a_ned_m_s2=a, yaw_rad=yaw, yaw_rate_rad_s=yaw_rate
    )
