"""The endpoint's small request/answer services that are not commands: the parameter
protocol (PARAM_REQUEST_LIST / _READ / PARAM_SET, values on the wire as the dialect packs
them), PING, the mission protocol (no missions are simulated: an empty list, an ACK)
and ArduCopter's REQUEST_DATA_STREAM groups.
"""

from __future__ import annotations

import math
from typing import Any

from sitl.commander import Severity
from sitl.mavlink_core import EndpointCore
from sitl.mavlink_link import Addr, Link
from sitl.mavlink_ports import DATA_STREAM_GROUPS


class ServicesMixin(EndpointCore):
    """Parameter, ping, mission and data-stream handlers of the endpoint."""

    def _on_request_data_stream(self, link: Link, addr: Addr, m: Any) -> None:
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

    def _on_ping(self, link: Link, addr: Addr, m: Any) -> None:
        if m.target_system != 0 or m.target_component != 0:
            return  # a reply to someone's ping, not a request
        self._send(
            link,
            self.mav.ping_encode(m.time_usec, m.seq, m.get_srcSystem(), m.get_srcComponent()),
            addr,
        )

    def _on_mission_request_list(self, link: Link, addr: Addr, m: Any) -> None:
        if self._for_us(m):
            msg = self.mav.mission_count_encode(
                m.get_srcSystem(), m.get_srcComponent(), 0, m.mission_type
            )
            self._send(link, msg, addr)

    def _on_mission_clear_all(self, link: Link, addr: Addr, m: Any) -> None:
        if self._for_us(m):
            msg = self.mav.mission_ack_encode(
                m.get_srcSystem(), m.get_srcComponent(), 0, m.mission_type
            )
            self._send(link, msg, addr)

    def _on_mission_count(self, link: Link, addr: Addr, m: Any) -> None:
        if self._for_us(m):  # missions are not simulated
            msg = self.mav.mission_ack_encode(
                m.get_srcSystem(),
                m.get_srcComponent(),
                self._m.MAV_MISSION_UNSUPPORTED,
                m.mission_type,
            )
            self._send(link, msg, addr)

    def _param_value(self, name: str) -> Any:
        spec = self.params.spec(name)
        return self.mav.param_value_encode(
            name.encode("ascii"),
            self.params.wire_value(name, self.dialect.param_bytewise),
            int(spec.type),
            len(self.params),
            self.params.index_of(name),
        )

    def _on_param_request_list(self, link: Link, addr: Addr, m: Any) -> None:
        if not self._for_us(m):
            return
        for name, _ in self.params.items():
            self._send(link, self._param_value(name), addr)

    def _on_param_request_read(self, link: Link, addr: Addr, m: Any) -> None:
        """An unknown name gets no answer in either autopilot; an unknown index gets PX4's
        "[pm] unknown param ID" text (ArduPilot: silence)."""
        if not self._for_us(m):
            return
        if m.param_index >= 0:
            if m.param_index >= len(self.params):
                self.stats["param_unknown"] += 1
                if self.dialect.name == "px4":
                    self.send_status_text(Severity.INFO, f"[pm] unknown param ID: {m.param_index}")
                return
            name = self.params.name_at(m.param_index)
        else:
            name = _text(m.param_id)
            if name not in self.params:
                self.stats["param_unknown"] += 1
                return
        self._send(link, self._param_value(name), addr)

    def _on_param_set(self, link: Link, addr: Addr, m: Any) -> None:
        """As the real parameter servers answer (PX4 ``mavlink_parameters.cpp``, ArduPilot
        ``GCS_Param.cpp``):

        - unknown name: PX4 says "[pm] unknown param: NAME"; ArduPilot ignores it;
        - PX4, ``param_type`` not the parameter's own: "[pm] param types mismatch param:
          NAME", nothing written, no PARAM_VALUE; ArduPilot casts any type;
        - ArduPilot, NaN or infinite: ignored.
        Written values are echoed in a PARAM_VALUE. Beyond the real ones, the shim refuses a
        value outside the documented range (the real autopilots leave that check to the
        ground station): it echoes the value in force and says why.
        """
        if not self._for_us(m):
            return
        name = _text(m.param_id)
        px4 = self.dialect.name == "px4"
        if name not in self.params:
            self.stats["param_set_rejected"] += 1
            if px4:
                self.send_status_text(Severity.INFO, f"[pm] unknown param: {name}")
            return
        spec = self.params.spec(name)
        if px4 and not self.params.wire_type_matches(spec, int(m.param_type)):
            self.stats["param_set_rejected"] += 1
            self.send_status_text(Severity.INFO, f"[pm] param types mismatch param: {name}")
            return
        if not px4 and not math.isfinite(m.param_value):
            self.stats["param_set_rejected"] += 1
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


def _text(v: Any) -> str:
    if isinstance(v, bytes):
        v = v.decode("ascii", errors="replace")
    return str(v).split("\x00", 1)[0]
