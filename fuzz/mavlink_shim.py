"""Target ``mavlink_shim``: UDP datagrams into the SITL shim's MAVLink endpoint.

A real :class:`~sitl.mavlink_px4.MavlinkEndpoint` (PX4 dialect, SITL instance
:data:`INSTANCE`) with its commander and quadrotor, no PyBullet: each datagram goes over
loopback UDP to the API or GCS port, then one tick runs (``service``, the commander's
target, one physics step). Property, after every datagram:

1. No handler raised (``stats``: ``handler_errors`` and ``internal_errors`` stay 0):
   a bad message is refused with a reason, never by an exception.
2. A SET_POSITION_TARGET_LOCAL_NED or SET_ATTITUDE_TARGET with a non-finite value in a
   field its type_mask says is used is never accepted as a setpoint.
3. The commander's target (what the vehicle flies) builds, controls every axis in
   setpoint mode, and the vehicle's state stays finite.

and after the whole input: the shim still answers REQUEST_MESSAGE(HEARTBEAT).

Input format: datagrams as ``u16 little-endian header | chunk``; the low 15 bits of the
header are the chunk's length, the top bit sends it to the GCS port instead of the API
port; a length past the end takes the rest. A chunk is sent as it is when it starts with a
MAVLink magic byte, else packed by :func:`fuzz.mavframe.frame` as one well-formed message
of a type in :data:`TYPES` (see there). Build inputs with :func:`pack`.
"""

from __future__ import annotations

import math
import os
import select
import socket
import struct
import time
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

from fuzz.mavframe import frame  # noqa: E402
from fuzz.targets import PropertyViolation  # noqa: E402
from sitl.commander import Commander  # noqa: E402
from sitl.dialects import dialect_for  # noqa: E402
from sitl.mavlink_px4 import (  # noqa: E402
    ACC_BITS,
    ATT_ATTITUDE_IGNORE,
    ATT_THROTTLE_IGNORE,
    CMD_REQUEST_MESSAGE,
    POS_BITS,
    VEL_BITS,
    YAW_IGNORE,
    YAW_RATE_IGNORE,
    MavlinkEndpoint,
    MavlinkPorts,
)
from sitl.params import ParamStore  # noqa: E402
from sitl.vehicle import ControlTarget, QuadParams, Quadrotor, VehicleState  # noqa: E402

INSTANCE = 222
"""SITL instance of the fuzzer's shim (ports 14802/14762/18792/14772); tests use 220-229."""
MAX_DATAGRAMS = 16
GCS_BIT = 0x8000
MAVLINK = dialect_for("px4").mavlink
MSG_ID_HEARTBEAT = 0
TYPES = (
    "HEARTBEAT",
    "COMMAND_LONG",
    "COMMAND_INT",
    "SET_MODE",
    "PARAM_REQUEST_LIST",
    "PARAM_REQUEST_READ",
    "PARAM_SET",
    "SET_POSITION_TARGET_LOCAL_NED",
    "SET_ATTITUDE_TARGET",
    "PING",
    "MISSION_REQUEST_LIST",
    "MISSION_CLEAR_ALL",
    "MISSION_COUNT",
)
"""What the shim handles (and a HEARTBEAT): the types of structured chunks."""


def pack(datagrams: Sequence[bytes | tuple[bytes, bool]]) -> bytes:
    """Datagrams (optionally ``(payload, to_gcs)``) -> one fuzz input."""
    out = []
    for d in datagrams:
        payload, gcs = d if isinstance(d, tuple) else (d, False)
        out.append(struct.pack("<H", len(payload) | (GCS_BIT if gcs else 0)) + payload)
    return b"".join(out)


def split(data: bytes) -> Iterator[tuple[bytes, bool]]:
    """Inverse of :func:`pack`, total: every byte string splits into datagrams."""
    i = 0
    for _ in range(MAX_DATAGRAMS):
        if i + 2 > len(data):
            return
        (head,) = struct.unpack_from("<H", data, i)
        n = head & ~GCS_BIT
        yield data[i + 2 : i + 2 + n], bool(head & GCS_BIT)
        i += 2 + n


def _used(mask: int, bits: Sequence[int]) -> list[bool]:
    return [not mask & b for b in bits]


def bad_setpoint(msg: Any) -> bool:
    """A setpoint message with a non-finite value in a field it says it uses."""
    kind = msg.get_type()
    if kind == "SET_POSITION_TARGET_LOCAL_NED":
        mask = int(msg.type_mask)
        fields = {
            POS_BITS: (msg.x, msg.y, msg.z),
            VEL_BITS: (msg.vx, msg.vy, msg.vz),
            ACC_BITS: (msg.afx, msg.afy, msg.afz),
        }
        for group, values in fields.items():
            low = (group & -group).bit_length() - 1
            for used, v in zip(
                _used(mask, [1 << (low + i) for i in range(3)]), values, strict=True
            ):
                if used and not math.isfinite(v):
                    return True
        return (not mask & YAW_IGNORE and not math.isfinite(msg.yaw)) or (
            not mask & YAW_RATE_IGNORE and not math.isfinite(msg.yaw_rate)
        )
    if kind == "SET_ATTITUDE_TARGET":
        mask = int(msg.type_mask)
        rates = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
        if any(
            u and not math.isfinite(v) for u, v in zip(_used(mask, [1, 2, 4]), rates, strict=True)
        ):
            return True
        if not mask & ATT_THROTTLE_IGNORE and not math.isfinite(msg.thrust):
            return True
        return not mask & ATT_ATTITUDE_IGNORE and not all(math.isfinite(q) for q in msg.q)
    return False


def _check_target(target: ControlTarget) -> None:
    if target.mode == "setpoint":
        free = np.isnan(target.p_ned_m) & np.isnan(target.v_ned_m_s) & np.isnan(target.a_ned_m_s2)
        if free.any():
            raise PropertyViolation(
                f"a setpoint leaves axes {np.flatnonzero(free)} uncontrolled: {target}"
            )


class ShimHarness:
    """One shim on loopback and a client socket that talks to it (a stranger's address)."""

    def __init__(self, instance: int = INSTANCE) -> None:
        self.ports = MavlinkPorts.for_instance(instance)
        self.params = ParamStore("px4")
        self.commander = Commander(self.params, np.zeros(3), 0.0, "px4")
        self.endpoint = MavlinkEndpoint(self.commander, self.params, self.ports, "px4")
        self.vehicle = Quadrotor(QuadParams(), VehicleState.at_rest(np.zeros(3), 0.0))
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.parser = MAVLINK.MAVLink(None, srcSystem=200, srcComponent=1)
        self.parser.robust_parsing = True
        self.t_s = 0.0

    def close(self) -> None:
        self.sock.close()
        self.endpoint.close()

    def __enter__(self) -> ShimHarness:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _tick(self) -> None:
        self.endpoint.service(self.t_s, time.monotonic(), self.vehicle.state)
        target = self.commander.update(self.t_s, self.vehicle.state)
        _check_target(target)
        self.vehicle.step(target)
        self.t_s += self.vehicle.dt_s
        st = self.vehicle.state
        for name in ("p_ned_m", "v_ned_m_s", "q_ned_frd", "w_frd_rad_s"):
            if not np.all(np.isfinite(getattr(st, name))):
                raise PropertyViolation(f"vehicle state {name} not finite: {getattr(st, name)}")

    def _expected_setpoints(self, payload: bytes) -> int:
        """How many setpoints this datagram may add: its clean setpoint messages."""
        parser = MAVLINK.MAVLink(None)
        parser.robust_parsing = True
        try:
            msgs = parser.parse_buffer(payload) or []
        except Exception:  # the shim counts these as parse errors and drops the datagram
            return 0
        kinds = ("SET_POSITION_TARGET_LOCAL_NED", "SET_ATTITUDE_TARGET")
        return sum(1 for m in msgs if m.get_type() in kinds and not bad_setpoint(m))

    def send(self, payload: bytes, to_gcs: bool = False) -> None:
        """One datagram, one tick, and the per-datagram properties."""
        stats = self.endpoint.stats
        before = stats["setpoints"]
        port = self.ports.gcs_local if to_gcs else self.ports.api_local
        try:
            self.sock.sendto(payload, ("127.0.0.1", port))
        except OSError:  # over the loopback MTU (64 KiB): nothing goes out
            return
        self._tick()
        for key in ("handler_errors", "internal_errors"):
            if stats[key]:
                raise PropertyViolation(f"shim {key} = {stats[key]} after {payload[:64]!r}")
        added, allowed = stats["setpoints"] - before, self._expected_setpoints(payload)
        if added > allowed:
            raise PropertyViolation(
                f"{added} setpoints accepted from a datagram with {allowed} clean ones: {payload[:96]!r}"
            )

    def _drain(self) -> Iterator[Any]:
        while True:
            try:
                data = self.sock.recv(65535)
            except BlockingIOError:
                return
            yield from self.parser.parse_buffer(data) or []

    def answers_heartbeat(self, timeout_s: float = 1.0) -> bool:
        """REQUEST_MESSAGE(HEARTBEAT) from our socket gets a HEARTBEAT back."""
        list(self._drain())
        ask = self.parser.command_long_encode(
            1, 1, CMD_REQUEST_MESSAGE, 0, MSG_ID_HEARTBEAT, 0, 0, 0, 0, 0, 0
        )
        self.sock.sendto(ask.pack(self.parser), ("127.0.0.1", self.ports.api_local))
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self._tick()
            select.select([self.sock], [], [], 0.01)
            for m in self._drain():
                if m.get_type() == "HEARTBEAT" and m.get_srcSystem() == self.endpoint.sysid:
                    return True
        return False

    def run(self, data: bytes) -> None:
        """The whole property on one fuzz input."""
        for seq, (chunk, to_gcs) in enumerate(split(data)):
            self.send(frame(MAVLINK, TYPES, chunk, seq), to_gcs)
        if not self.answers_heartbeat():
            raise PropertyViolation("the shim no longer answers REQUEST_MESSAGE(HEARTBEAT)")


def check(data: bytes) -> None:
    # A fresh shim per input: a crash reproduces from its file alone.
    with ShimHarness() as h:
        h.run(data)
