"""What the MAVSDK backend does differently on ArduCopter (issue 16 #7).

MAVSDK 4.1 drives ArduPilot through the same plugins as PX4, but three things it does
there would not fly a mission:

- **Streams.** A real ArduCopter sends nothing but HEARTBEAT until a client asks; MAVSDK
  asks only for EXTENDED_SYS_STATE (1 Hz) and home, so positions and attitude came only
  when another client had set stream rates on that port. We ask for every message the
  backend reads with SET_MESSAGE_INTERVAL (ArduPilot's per-message request; the
  telemetry plugin's ``set_rate_*`` sends the same command, for fewer messages).
- **Modes.** MAVSDK's ``FlightMode.Hold`` is ArduCopter BRAKE (17), which it picks before
  arming in LAND ("Arm: BRAKE mode not armable") and for ``offboard.stop()``; its telemetry
  reports BRAKE as ``UNKNOWN``. So mode changes go as COMMAND_LONG DO_SET_MODE with
  ArduCopter's own numbers (``mavlink_direct.send_command``: the command's COMMAND_ACK;
  ArduPilot acknowledges DO_SET_MODE, not the SET_MODE message), confirmed from the
  HEARTBEAT, and the mode's name is ArduCopter's (GUIDED, LOITER, BRAKE), as the pymavlink
  backend reports it.
- **Arming.** ArduCopter refuses with MAV_RESULT_FAILED (MAVSDK: ``FAILED``) while its
  pre-arm checks fail, and arms only in a mode that allows it: GUIDED first.

What MAVSDK already does right there: ``offboard.start()`` asks for GUIDED, and its
``VelocityBodyYawspeed`` setpoints (SET_POSITION_TARGET_LOCAL_NED, MAV_FRAME_BODY_NED,
type_mask 0x5C7: velocity and yaw rate) are what ArduCopter's GUIDED obeys, the velocity
rotated by the heading; ``action.takeoff()`` sends NAV_TAKEOFF with param7 the height set
by ``set_takeoff_altitude`` (kept in MAVSDK: ArduCopter has no such parameter).
"""

from __future__ import annotations

import asyncio
import json
import math
import time
from collections.abc import Mapping
from typing import Any

from mavsdk.asyncio.plugins.mavlink_direct import MavlinkDirectError, MavlinkMessage

from i2s_flight.autopilot.base import CommandDenied, CommandTimeout, NotConnected, Telemetry
from i2s_flight.autopilot.modes import ARDUCOPTER_NUMBER, arducopter_mode_name

# MAVLink ids (common message set; the same in every dialect).
MSG_SYS_STATUS = 1
MSG_ATTITUDE_QUATERNION = 31
MSG_LOCAL_POSITION_NED = 32
MSG_HOME_POSITION = 242
MSG_EXTENDED_SYS_STATE = 245
CMD_DO_SET_MODE = 176
CMD_SET_MESSAGE_INTERVAL = 511
MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MODE_FLAG_SAFETY_ARMED = 128
MAV_RESULT_NAMES = {
    0: "ACCEPTED",
    1: "TEMPORARILY_REJECTED",
    2: "DENIED",
    3: "UNSUPPORTED",
    4: "FAILED",
    5: "IN_PROGRESS",
    6: "CANCELLED",
}

# What the backend reads, at the rates the pymavlink backend asks ArduCopter for.
STREAMS_HZ: Mapping[int, float] = {
    MSG_LOCAL_POSITION_NED: 30.0,
    MSG_ATTITUDE_QUATERNION: 30.0,
    MSG_EXTENDED_SYS_STATE: 5.0,
    MSG_SYS_STATUS: 2.0,  # MAVSDK's health (the pre-arm bit, sensors)
    # ArduCopter has no home for ~20 s after boot and ACCEPTs a REQUEST_MESSAGE for it
    # with nothing sent; MAVSDK's own request (every 2 s until home comes) then stalled
    # (the contract test saw no home for 10 s). Streamed, it comes once set, and again
    # after the arming moves it.
    MSG_HOME_POSITION: 1.0,
}
MODE_CONFIRM_S = 2.5  # a HEARTBEAT comes at 1 Hz: allow two and a half
ARM_MODE = "GUIDED"  # ArduCopter arms and takes off only here (of the modes a mission uses)
HOLD_MODE = "LOITER"  # holds position, like PX4's HOLD; BRAKE is MAVSDK's choice
OFFBOARD_MODE = "GUIDED"
# ArduCopter's answers that mean "not yet" while its pre-arm checks fail.
ARM_NOT_YET = frozenset({"FAILED", "COMMAND_DENIED", "TEMPORARILY_REJECTED", "BUSY"})


def command_long(sysid: int, compid: int, command: int, *params: float) -> Any:
    """A COMMAND_LONG as ``mavlink_direct`` sends it (unused params 0, as ArduPilot's)."""
    full = [float(p) for p in params] + [0.0] * (7 - len(params))
    fields: dict[str, float] = {"target_system": sysid, "target_component": compid}
    fields |= {"command": command, "confirmation": 0}
    fields |= {f"param{i + 1}": p for i, p in enumerate(full)}
    return MavlinkMessage(
        message_name="COMMAND_LONG",
        target_system_id=sysid,
        target_component_id=compid,
        fields_json=json.dumps(fields),
    )


def interval_command(sysid: int, compid: int, msg_id: int, rate_hz: float) -> Any:
    return command_long(sysid, compid, CMD_SET_MESSAGE_INTERVAL, msg_id, 1e6 / rate_hz)


def set_mode_command(sysid: int, compid: int, mode: str, armed: bool) -> Any:
    """DO_SET_MODE with ArduCopter's mode number (param2); ValueError for an unknown name."""
    try:
        number = ARDUCOPTER_NUMBER[mode]
    except KeyError:
        raise ValueError(
            f"ardupilot: cannot set mode {mode!r}; known: {', '.join(sorted(ARDUCOPTER_NUMBER))}"
        ) from None
    base = MODE_FLAG_CUSTOM_MODE_ENABLED | (MODE_FLAG_SAFETY_ARMED if armed else 0)
    return command_long(sysid, compid, CMD_DO_SET_MODE, base, number)


def ack_result(ack: Any) -> str:
    """The MAV_RESULT name of a ``send_command`` answer ("" when it carried no ack)."""
    try:
        result = int(json.loads(ack.fields_json)["result"])
    except (ValueError, KeyError, TypeError, AttributeError):
        return ""
    return MAV_RESULT_NAMES.get(result, f"MAV_RESULT {result}")


def heartbeat_mode(fields_json: str) -> str | None:
    """ArduCopter's mode name from a HEARTBEAT's fields (None when it cannot be read)."""
    try:
        custom_mode = json.loads(fields_json)["custom_mode"]
    except (ValueError, KeyError, TypeError):
        return None
    if not isinstance(custom_mode, int | float) or not math.isfinite(custom_mode):
        return None
    return arducopter_mode_name(int(custom_mode))


class ArduPilotCommands:
    """ArduCopter's mode changes for :class:`~i2s_flight.autopilot.mavsdk.MavsdkAutopilot`
    (a mixin: the attributes are its own)."""

    name: str
    _direct: Any
    _closed: bool
    _sysid: int
    _mode: str
    _armed: bool
    _last_text: str

    def telemetry(self) -> Telemetry:
        raise NotImplementedError

    async def _confirm_mode(self, mode: str, timeout_s: float, mark: int | None = None) -> None:
        raise NotImplementedError

    async def _direct_command(self, what: str, command: Any, timeout_s: float) -> None:
        """A COMMAND_LONG through ``mavlink_direct`` (MAVSDK resends it until its ACK)."""
        if self._direct is None or self._closed:
            raise NotConnected(f"{self.name}.{what}")
        try:
            ack = await asyncio.wait_for(self._direct.send_command(command), timeout_s)
        except TimeoutError:
            raise CommandTimeout(what, 1, timeout_s) from None
        except MavlinkDirectError as e:
            raise CommandTimeout(what, 3, 0.5) from e  # no final COMMAND_ACK came back
        result = ack_result(ack)
        if not result:  # an empty answer: MAVSDK's retries ended without an ack
            raise CommandTimeout(what, 3, 0.5)
        if result != "ACCEPTED":
            raise CommandDenied(what, result, self._last_text)

    async def _set_mode_ardupilot(self, mode: str, timeout_s: float) -> None:
        """ArduCopter: DO_SET_MODE with its own number, then the mode in the HEARTBEAT."""
        end = time.monotonic() + timeout_s
        if self._mode != mode:
            command = set_mode_command(self._sysid, 1, mode, self._armed)
            await self._direct_command(f"set mode {mode}", command, timeout_s)
        await self._confirm_mode(mode, min(MODE_CONFIRM_S, max(0.05, end - time.monotonic())))
