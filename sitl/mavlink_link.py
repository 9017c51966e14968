"""One MAVLink link of the simulated autopilot: its UDP socket, its pymavlink
parser/packer, the peers it has heard and its stream schedule; and the decoded form of
a COMMAND_LONG / COMMAND_INT that the command handlers (:mod:`sitl.mavlink_commands`)
answer.

PX4 SITL opens two such links (API/offboard and ground station); the endpoint
(:mod:`sitl.mavlink_px4`) owns them and reads them once per physics tick.
"""

from __future__ import annotations

import socket
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from i2s_flight.autopilot.signing import SignedLink
from sitl.commander import CommandResult
from sitl.dialects import Dialect

PEER_TIMEOUT_S = 10.0  # wall seconds; MAVSDK forgets a silent UDP peer after 10 s too
RCVBUF_BYTES = (
    1 << 20
)  # bursts (parameter uploads, floods) wait for the next tick; the kernel may cap it

Addr = tuple[str, int]


class Link:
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
class Command:
    link: Link
    addr: Addr
    src_system: int
    src_component: int
    command: int
    params: tuple[float, float, float, float, float, float, float]
    frame: int | None  # COMMAND_INT only
    is_int: bool
    replies: list[Any] = field(default_factory=list)  # sent to the sender after the ACK


CommandHandler = Callable[[Command], CommandResult | None]
