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

The files, one job each: this one owns the links and the tick (receive, dispatch,
heartbeat, streams, lockstep sync); ``mavlink_ports.py`` ports, geodesy, stream rates;
``mavlink_link.py`` one link's socket and parser; ``mavlink_core.py`` the shared state
and sending (and why mixins); ``mavlink_telemetry.py`` the message builders;
``mavlink_commands.py`` COMMAND_LONG/INT; ``mavlink_services.py`` parameters, PING,
missions, data streams; ``mavlink_setpoints.py`` offboard setpoints;
``mavlink_signing.py`` signing; ``mavlink_ftp.py`` MAVLink FTP (refused: no files). Every name is still importable from here.
"""

from __future__ import annotations

import logging
import math
import time
from collections import Counter
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import common as _common

from i2s_flight.autopilot.signing import RefusalLog, SigningKey
from sitl.commander import Commander
from sitl.dialects import dialect_for
from sitl.mavlink_commands import (
    CMD_COMPONENT_ARM_DISARM,
    CMD_DO_REPOSITION,
    CMD_DO_SET_MODE,
    CMD_GET_MESSAGE_INTERVAL,
    CMD_NAV_LAND,
    CMD_NAV_RETURN_TO_LAUNCH,
    CMD_NAV_TAKEOFF,
    CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    CMD_REQUEST_MESSAGE,
    CMD_SET_MESSAGE_INTERVAL,
    MSG_SET_MODE,
    CommandsMixin,
)
from sitl.mavlink_ftp import FtpMixin
from sitl.mavlink_link import PEER_TIMEOUT_S, RCVBUF_BYTES, Addr, CommandHandler, Link
from sitl.mavlink_ports import (
    API_RATES_HZ,
    DATA_STREAM_GROUPS,
    EARTH_RADIUS_M,
    GCS_RATES_HZ,
    GeoRef,
    MavlinkPorts,
)
from sitl.mavlink_px4_streams import PX4_GCS_HZ, PX4_ONBOARD_HZ, Px4StreamsMixin
from sitl.mavlink_services import ServicesMixin
from sitl.mavlink_setpoints import (
    ACC_BITS,
    ATT_ATTITUDE_IGNORE,
    ATT_PITCH_RATE_IGNORE,
    ATT_ROLL_RATE_IGNORE,
    ATT_THROTTLE_IGNORE,
    ATT_YAW_RATE_IGNORE,
    FORCE_SET,
    POS_BITS,
    SETPOINT_LIMIT,
    VEL_BITS,
    YAW_IGNORE,
    YAW_RATE_IGNORE,
    SetpointsMixin,
)
from sitl.mavlink_signing import SigningMixin
from sitl.mavlink_telemetry import (
    GRAVITY_M_S2,
    SENSOR_PREARM_CHECK,
    SENSORS_PRESENT,
    TelemetryMixin,
)
from sitl.params import ParamStore
from sitl.realism import HomeDrift
from sitl.vehicle import VehicleState

# Every name that lived here before the split into sitl/mavlink_*.py still imports from here.
__all__ = [
    "ACC_BITS",
    "API_RATES_HZ",
    "ATT_ATTITUDE_IGNORE",
    "ATT_PITCH_RATE_IGNORE",
    "ATT_ROLL_RATE_IGNORE",
    "ATT_THROTTLE_IGNORE",
    "ATT_YAW_RATE_IGNORE",
    "CMD_COMPONENT_ARM_DISARM",
    "CMD_DO_REPOSITION",
    "CMD_DO_SET_MODE",
    "CMD_GET_MESSAGE_INTERVAL",
    "CMD_NAV_LAND",
    "CMD_NAV_RETURN_TO_LAUNCH",
    "CMD_NAV_TAKEOFF",
    "CMD_REQUEST_AUTOPILOT_CAPABILITIES",
    "CMD_REQUEST_MESSAGE",
    "CMD_SET_MESSAGE_INTERVAL",
    "DATA_STREAM_GROUPS",
    "EARTH_RADIUS_M",
    "FORCE_SET",
    "GCS_RATES_HZ",
    "GRAVITY_M_S2",
    "HEARTBEAT_PERIOD_S",
    "MAX_DATAGRAMS_PER_SERVICE",
    "MSG_SET_MODE",
    "PEER_TIMEOUT_S",
    "POS_BITS",
    "RCVBUF_BYTES",
    "SENSORS_PRESENT",
    "SENSOR_PREARM_CHECK",
    "SETPOINT_LIMIT",
    "VEL_BITS",
    "YAW_IGNORE",
    "YAW_RATE_IGNORE",
    "Addr",
    "CommandHandler",
    "GeoRef",
    "MavlinkEndpoint",
    "MavlinkPorts",
]

log = logging.getLogger(__name__)

MAX_DATAGRAMS_PER_SERVICE = 256
# What ArduCopter's streams leave out until its EKF has aligned (ids are the same in both
# dialects).
_POSITIONS = frozenset(
    {_common.MAVLINK_MSG_ID_LOCAL_POSITION_NED, _common.MAVLINK_MSG_ID_GLOBAL_POSITION_INT}
)
_HOME = frozenset({_common.MAVLINK_MSG_ID_HOME_POSITION})
_POSITIONS_AND_HOME = _POSITIONS | _HOME
_NOTHING: frozenset[int] = frozenset()
HEARTBEAT_PERIOD_S = 1.0


class MavlinkEndpoint(
    TelemetryMixin,
    Px4StreamsMixin,
    CommandsMixin,
    ServicesMixin,
    SetpointsMixin,
    SigningMixin,
    FtpMixin,
):
    """PX4-looking MAVLink endpoint over UDP. Not thread-safe: call from the sim loop only.

    This class owns the links and the tick (receive, dispatch, heartbeat, streams); the
    mixins (sitl/mavlink_*.py, one job each; :mod:`sitl.mavlink_core` says why mixins)
    build the telemetry and answer commands, services, setpoints and signing."""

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
        self.links: list[Link] = []
        try:
            self.links.append(
                Link(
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
                Link(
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
        px4 = self.dialect.name == "px4"
        # Strict PX4: its "onboard" and "normal" stream sets (sitl/mavlink_px4_streams.py);
        # ideal: the shim's light set.
        real_sets = px4 and commander.realism.px4_stream_sets
        self._defaults_hz: dict[str, Mapping[str, float]] = {
            "api": PX4_ONBOARD_HZ if real_sets else API_RATES_HZ,
            "gcs": PX4_GCS_HZ if real_sets else GCS_RATES_HZ,
        }
        self._builders = self._telemetry_builders()
        if px4:
            self._builders.update(self._px4_builders())
        self._not_streamable = {
            self._m.MAVLINK_MSG_ID_HEARTBEAT,
            self._m.MAVLINK_MSG_ID_AUTOPILOT_VERSION,
        }
        self._name_to_id = {
            name: getattr(self._m, f"MAVLINK_MSG_ID_{name}")
            for name in set(API_RATES_HZ)
            | set(GCS_RATES_HZ)
            | set(PX4_ONBOARD_HZ)
            | set(PX4_GCS_HZ)
        }
        self._id_to_name = {i: name for name, i in self._name_to_id.items()}
        quiet = commander.realism.streams_only_when_asked  # ArduCopter: nothing unasked
        for link in self.links:
            for name, hz in self._defaults_hz[link.name].items():
                link.intervals_s[self._name_to_id[name]] = math.inf if quiet else 1.0 / hz
        self._handlers = {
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
            "FILE_TRANSFER_PROTOCOL": self._on_file_transfer_protocol,
        }
        if px4:
            self._handlers["TIMESYNC"] = self._on_timesync
        self._commands = self._command_table()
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
                    msg = self._builders[msg_id]()
                    if msg is not None:
                        self._guard(self._send, link, msg)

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
    def _receive(self, link: Link) -> None:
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

    def _dispatch(self, link: Link, addr: Addr, msg: Any) -> None:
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

    def _stream(self, link: Link) -> None:
        t = self._t_s
        withheld = self._withheld()
        for msg_id, interval in link.intervals_s.items():
            if not math.isfinite(interval):
                continue
            due = link.next_t_s.get(msg_id, -math.inf)
            if t + 1e-9 < due:
                continue
            link.next_t_s[msg_id] = t + interval if t - due > interval else due + interval
            if msg_id in withheld:
                continue
            msg = self._builders[msg_id]()
            if msg is not None:  # None: nothing to report now (PX4 sends a stream on data)
                self._send(link, msg)

    def _withheld(self) -> frozenset[int]:
        """ArduCopter sends no position until its EKF has aligned (about 41 s after a cold
        boot on the real one; sitl/realism.py): the streams leave them out until then.
        (Deterministic lockstep's per-frame sync still sends them: it is the clock.)"""
        if self.dialect.name != "ardupilot":
            return _NOTHING
        if not self.home_set():
            return _POSITIONS_AND_HOME
        return _NOTHING if self.commander.prearm_passed(self._t_s) else _POSITIONS

    def home_set(self) -> bool:
        """ArduCopter sends HOME_POSITION only once its EKF has set home (sitl/realism.py)."""
        return self._t_s >= self.commander.realism.home_set_s

    def _flush_status_texts(self) -> None:
        q = self.commander.status_texts
        while q:
            severity, text = q.popleft()
            self.send_status_text(severity, text)
