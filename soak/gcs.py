"""A ground station on the shim's GCS link: what the autopilot itself says, in ``gcs.jsonl``.

The GCS link is not behind the fault proxy, so this is the soak's independent witness of
the vehicle: modes, armed state and system status (HEARTBEAT), position and velocity with
the autopilot's own (sim) time (LOCAL_POSITION_NED), landed state (EXTENDED_SYS_STATE)
and status texts (STATUSTEXT: the offboard-loss failsafe announces itself there). It also
reads ``COM_OF_LOSS_T``, the failsafe timeout the invariants need.

A daemon thread reads a blocking UDP socket bound at the link's remote port, so a busy
app event loop never delays the timestamps. Each record is written, then applied to
:attr:`GcsMonitor.view` with the checker's own :func:`soak.view.apply_record`.
"""

from __future__ import annotations

import contextlib
import logging
import math
import socket
import threading
import time
from typing import Any

from pymavlink.dialects.v20 import common as mavlink2

from i2s_flight.autopilot.modes import px4_mode_name
from soak.jsonl import JsonlWriter
from soak.view import VehicleView, apply_record

log = logging.getLogger(__name__)

FAILSAFE_TEXT = "Failsafe: no offboard signal"
LOSS_PARAM = "COM_OF_LOSS_T"
# The ground station sets the vehicle up for the room, as a user flying indoors must: PX4
# with no RC answers an offboard loss with Return, which climbs to RTL_RETURN_ALT (60 m by
# default) into the ceiling; 1.5 m clears the furniture and stays below it.
ROOM_PARAMS = {"RTL_RETURN_ALT": 1.5}
_KEPT = {"HEARTBEAT", "LOCAL_POSITION_NED", "EXTENDED_SYS_STATE", "STATUSTEXT", "PARAM_VALUE"}


class GcsMonitor:
    """Listen on ``bind`` (the shim's gcs_remote); ``shim_addr`` is the shim's gcs_local."""

    def __init__(self, bind: tuple[str, int], shim_addr: tuple[str, int], out: JsonlWriter) -> None:
        self.out = out
        self.shim_addr = shim_addr
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self.sock.bind(bind)
        except OSError as e:
            self.sock.close()
            raise OSError(e.errno, f"GcsMonitor: cannot bind UDP {bind}: {e.strerror}") from e
        self.sock.settimeout(0.1)
        self._mav = mavlink2.MAVLink(None, srcSystem=246, srcComponent=190)
        self._mav.robust_parsing = True
        self.view = VehicleView()
        self.loss_timeout_s: float | None = None
        self.room_set: set[str] = set()  # ROOM_PARAMS the autopilot has confirmed
        self.foreign = 0  # datagrams from anyone but our shim, dropped
        self._landed_state = -1
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="soak-gcs", daemon=True)

    def start(self) -> GcsMonitor:
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()

    def _run(self) -> None:
        next_ask = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_ask and (self.loss_timeout_s is None or self._room_unset()):
                next_ask = now + 1.0
                if self.loss_timeout_s is None:
                    self._ask_param(LOSS_PARAM)
                for name in self._room_unset():
                    self._set_param(name, ROOM_PARAMS[name])
            try:
                data, addr = self.sock.recvfrom(65535)
            except OSError:  # the timeout included
                continue
            if addr[:2] != self.shim_addr:
                # Another simulator's link (PX4's port numbering overlaps between instances).
                self.foreign += 1
                continue
            try:
                msgs = self._mav.parse_buffer(data) or []
            except Exception:  # a broken datagram must not stop the witness
                continue
            for msg in msgs:
                if msg.get_type() in _KEPT:
                    try:
                        record = self._record(msg, time.monotonic())
                    except Exception:
                        log.exception("gcs monitor: cannot handle %s", msg)
                        continue
                    if record is not None:
                        apply_record(self.view, record)

    def _room_unset(self) -> list[str]:
        return [n for n in ROOM_PARAMS if n not in self.room_set]

    def _set_param(self, name: str, value: float) -> None:
        msg = self._mav.param_set_encode(1, 1, name.encode(), value, mavlink2.MAV_PARAM_TYPE_REAL32)
        with contextlib.suppress(OSError):
            self.sock.sendto(msg.pack(self._mav), self.shim_addr)

    def _ask_param(self, name: str) -> None:
        msg = self._mav.param_request_read_encode(1, 1, name.encode(), -1)
        with contextlib.suppress(OSError):
            self.sock.sendto(msg.pack(self._mav), self.shim_addr)

    def _record(self, msg: Any, wall_s: float) -> dict[str, Any] | None:
        kind, out = msg.get_type(), self.out
        if kind == "HEARTBEAT":
            if msg.type == mavlink2.MAV_TYPE_GCS:
                return None
            return out.write(
                "heartbeat",
                wall_s=wall_s,
                mode=px4_mode_name(msg.custom_mode),
                armed=bool(msg.base_mode & mavlink2.MAV_MODE_FLAG_SAFETY_ARMED),
                system_status=int(msg.system_status),
            )
        if kind == "LOCAL_POSITION_NED":
            return out.write(
                "position",
                wall_s=wall_s,
                sim_s=msg.time_boot_ms / 1000.0,
                p_ned_m=[msg.x, msg.y, msg.z],
                v_ned_m_s=[msg.vx, msg.vy, msg.vz],
            )
        if kind == "EXTENDED_SYS_STATE":
            state = int(msg.landed_state)
            if state == self._landed_state:
                return None  # 1 Hz of the same value: only changes are logged
            self._landed_state = state
            return out.write("landed", wall_s=wall_s, landed_state=state)
        if kind == "STATUSTEXT":
            text = (
                msg.text
                if isinstance(msg.text, str)
                else bytes(msg.text).decode("ascii", "replace")
            )
            sim = self.view.sim_s
            return out.write(
                "statustext",
                wall_s=wall_s,
                sim_s=sim if math.isfinite(sim) else None,
                severity=int(msg.severity),
                text=text,
            )
        if kind == "PARAM_VALUE" and msg.param_id in ROOM_PARAMS:
            if abs(float(msg.param_value) - ROOM_PARAMS[msg.param_id]) < 1e-6:
                self.room_set.add(msg.param_id)
                return out.write("param", wall_s=wall_s, name=msg.param_id, value=msg.param_value)
            return None
        if kind == "PARAM_VALUE" and msg.param_id == LOSS_PARAM and self.loss_timeout_s is None:
            self.loss_timeout_s = float(msg.param_value)
            return out.write("param", wall_s=wall_s, name=LOSS_PARAM, value=self.loss_timeout_s)
        return None
