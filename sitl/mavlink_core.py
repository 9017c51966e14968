"""What every part of :class:`~sitl.mavlink_px4.MavlinkEndpoint` shares: its state
(declared here for mypy, set in ``MavlinkEndpoint.__init__``) and the sending side
(addressing, packing to every peer, STATUSTEXT, COMMAND_ACK).

The endpoint is split by job into mixins (telemetry builders, command handlers, the
small request/answer services, offboard setpoints, signing), each a subclass of
:class:`EndpointCore`, rather than into collaborator objects: every part reads the same
tick state (sim time, vehicle state, commander, dialect) and sends through the same
links, so one object with one ``self`` keeps each method exactly as it was, with no
back-references to thread through and no second place where that state could drift.
"""

from __future__ import annotations

import logging
from collections import Counter
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

from sitl.commander import Commander, CommandResult, Severity
from sitl.dialects import Dialect
from sitl.mavlink_link import Addr, Command, CommandHandler, Link
from sitl.mavlink_ports import GeoRef, MavlinkPorts
from sitl.params import ParamStore
from sitl.realism import HomeDrift
from sitl.vehicle import VehicleState

log = logging.getLogger("sitl.mavlink_px4")  # one logger for the whole endpoint, as before


class EndpointCore:
    """The endpoint's shared state and its sending side. Not used on its own."""

    commander: Commander
    params: ParamStore
    ports: MavlinkPorts
    dialect: Dialect
    sysid: int
    compid: int
    geo: GeoRef
    home_drift: HomeDrift
    stats: Counter[str]
    links: list[Link]
    mav: Any  # the dialect's MAVLink instance of the API link: message constructors
    _m: Any  # the dialect's generated module (ids, enums)
    _defaults_hz: dict[str, Mapping[str, float]]
    _builders: dict[int, Callable[[], Any]]
    _not_streamable: set[int]
    _name_to_id: dict[str, int]
    _id_to_name: dict[int, str]
    _handlers: dict[str, Callable[[Link, Addr, Any], None]]
    _commands: dict[int, CommandHandler]
    _t_s: float  # sim time of the current tick
    _wall_s: float  # wall time of the current tick
    _state: VehicleState | None
    _armed_time_s: float
    _unix0_s: float
    _statustext_id: int
    _said_wall_s: dict[str, float]
    freeze_local_position: bool

    if TYPE_CHECKING:  # a telemetry builder that the command handlers also send

        def _autopilot_version(self) -> Any: ...

        def home_set(self) -> bool: ...

    # --- addressing and sending -----------------------------------------------------------------
    def _for_us(self, msg: Any, component: bool = True) -> bool:
        ts = getattr(msg, "target_system", 0)
        tc = getattr(msg, "target_component", 0) if component else 0
        return ts in (0, self.sysid) and tc in (0, self.compid)

    def _send(self, link: Link, msg: Any, addr: Addr | None = None) -> None:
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

    def _ack(self, cmd: Command, result: CommandResult) -> None:
        self.stats[f"ack_{result.name}"] += 1
        msg = self.mav.command_ack_encode(
            cmd.command, int(result), 0, 0, cmd.src_system, cmd.src_component
        )
        self._send(cmd.link, msg, cmd.addr)

    # --- the tick's vehicle state ---------------------------------------------------------------
    @property
    def _st(self) -> VehicleState:
        assert self._state is not None, "service() has not run yet"
        return self._state

    def _boot_ms(self) -> int:
        return int(self._t_s * 1000.0) & 0xFFFFFFFF
