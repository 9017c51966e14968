"""The endpoint's commands: COMMAND_LONG / COMMAND_INT (and the SET_MODE message) decoded
into :class:`~sitl.mavlink_link.Command`, handed to one handler per MAV_CMD id, each
answered with one COMMAND_ACK (``UNSUPPORTED`` for an id with no handler) and then any
replies the handler queued (AUTOPILOT_VERSION, MESSAGE_INTERVAL, a requested message).

The handlers turn MAVLink units and frames (degrees, 1e7 lat/lon, custom modes, AMSL or
relative altitudes) into the commander's (NED metres, :class:`~sitl.commander.NavMode`).
"""

from __future__ import annotations

import math
from typing import Any

from pymavlink.dialects.v20 import common as _common

from sitl.commander import CommandResult, NavMode, Severity
from sitl.dialects import CUSTOM_MODE_ENABLED
from sitl.mavlink_core import EndpointCore
from sitl.mavlink_link import Addr, Command, CommandHandler, Link

# MAV_CMD ids the endpoint handles (pymavlink's generated common dialect).
CMD_NAV_RETURN_TO_LAUNCH = _common.MAV_CMD_NAV_RETURN_TO_LAUNCH
CMD_NAV_LAND = _common.MAV_CMD_NAV_LAND
CMD_NAV_TAKEOFF = _common.MAV_CMD_NAV_TAKEOFF
CMD_DO_SET_MODE = _common.MAV_CMD_DO_SET_MODE
CMD_DO_REPOSITION = _common.MAV_CMD_DO_REPOSITION
CMD_COMPONENT_ARM_DISARM = _common.MAV_CMD_COMPONENT_ARM_DISARM
CMD_GET_MESSAGE_INTERVAL = _common.MAV_CMD_GET_MESSAGE_INTERVAL
CMD_SET_MESSAGE_INTERVAL = _common.MAV_CMD_SET_MESSAGE_INTERVAL
CMD_REQUEST_MESSAGE = _common.MAV_CMD_REQUEST_MESSAGE
CMD_REQUEST_AUTOPILOT_CAPABILITIES = _common.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
MSG_SET_MODE = _common.MAVLINK_MSG_ID_SET_MODE  # ArduPilot ACKs the SET_MODE message as this


class CommandsMixin(EndpointCore):
    """Command handlers of :class:`~sitl.mavlink_px4.MavlinkEndpoint`."""

    def _command_table(self) -> dict[int, CommandHandler]:
        return {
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

    def _on_command_long(self, link: Link, addr: Addr, m: Any) -> None:
        if not self._for_us(m):
            return
        params = (m.param1, m.param2, m.param3, m.param4, m.param5, m.param6, m.param7)
        self._command(
            Command(
                link, addr, m.get_srcSystem(), m.get_srcComponent(), m.command, params, None, False
            )
        )

    def _on_command_int(self, link: Link, addr: Addr, m: Any) -> None:
        if not self._for_us(m):
            return
        params = (m.param1, m.param2, m.param3, m.param4, float(m.x), float(m.y), m.z)
        self._command(
            Command(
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

    def _command(self, cmd: Command) -> None:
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

    def _on_set_mode(self, link: Link, addr: Addr, m: Any) -> None:
        if not self._for_us(m, component=False):
            return
        mode = (
            self.dialect.modes.decode_custom(m.custom_mode)
            if m.base_mode & CUSTOM_MODE_ENABLED
            else None
        )
        result = self._set_mode(mode, f"custom_mode {m.custom_mode:#x}")
        if self.dialect.ack_set_mode_message:
            cmd = Command(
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

    def _cmd_arm_disarm(self, cmd: Command) -> CommandResult:
        p1, p2 = cmd.params[0], cmd.params[1]
        force = math.isfinite(p2) and any(
            abs(p2 - magic) < 0.5 for magic in self.dialect.force_magic
        )
        if p1 == 1.0:
            return self.commander.arm(self._t_s, self._st, force)
        if p1 == 0.0:
            return self.commander.disarm(self._t_s, self._st, force)
        return CommandResult.DENIED

    def _cmd_takeoff(self, cmd: Command) -> CommandResult:
        home_amsl = self.geo.to_global(self.commander.home_p_ned_m)[2]
        alt = self.dialect.takeoff_alt_m(cmd.params[6], home_amsl)
        return self.commander.takeoff(self._t_s, self._st, alt)

    def _cmd_land(self, cmd: Command) -> CommandResult:
        return self.commander.land(self._t_s, self._st)

    def _cmd_rtl(self, cmd: Command) -> CommandResult:
        return self.commander.rtl(self._t_s, self._st)

    def _cmd_set_mode(self, cmd: Command) -> CommandResult:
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

    def _cmd_reposition(self, cmd: Command) -> CommandResult:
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

    def _cmd_request_message(self, cmd: Command) -> CommandResult:
        p1 = cmd.params[0]
        builder = self._builders.get(int(p1)) if math.isfinite(p1) else None
        msg = builder() if builder is not None else None
        if msg is None:
            return CommandResult.DENIED
        if int(p1) == self._m.MAVLINK_MSG_ID_HOME_POSITION and not self.home_set():
            return CommandResult.ACCEPTED  # ArduCopter: accepted, and nothing until home is set
        cmd.replies.append(msg)
        return CommandResult.ACCEPTED

    def _cmd_request_capabilities(self, cmd: Command) -> CommandResult:
        cmd.replies.append(self._autopilot_version())
        return CommandResult.ACCEPTED

    def _cmd_set_message_interval(self, cmd: Command) -> CommandResult:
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

    def _cmd_get_message_interval(self, cmd: Command) -> CommandResult:
        p1 = cmd.params[0]
        if not math.isfinite(p1) or int(p1) not in self._builders:
            return CommandResult.DENIED
        msg_id = int(p1)
        interval = cmd.link.intervals_s.get(msg_id, math.inf)
        # round, not truncate: 100000 us stored as 0.1 s must read back as 100000 (PX4 does)
        interval_us = -1 if not math.isfinite(interval) else round(interval * 1e6)
        cmd.replies.append(self.mav.message_interval_encode(msg_id, interval_us))
        return CommandResult.ACCEPTED
