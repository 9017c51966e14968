"""A small pymavlink ground-station client for the SITL tests (real UDP, real parser).

It listens where a PX4 SITL client listens (``udpin`` on the instance's remote port),
so the simulator has to speak first, exactly as with PX4.
"""

from __future__ import annotations

import contextlib
import math
import os
import socket
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from sitl.mavlink_px4 import MavlinkPorts  # noqa: E402
from sitl.sim import SimConfig, Simulator  # noqa: E402

NAN = float("nan")
PX4_OFFBOARD = (6, 0)
PX4_LOITER = (4, 3)


def make_sim(instance: int, autopilot: str = "px4", speed: float = 4.0, **kw: Any) -> Simulator:
    """The shim for a protocol test: ideal (no pre-arm phase, no moving home) unless the
    test asks for the strict one; tests/autopilot/test_strict_shim.py flies that."""
    kw.setdefault("ideal", True)
    return Simulator(
        SimConfig(
            world="plain",
            instance=instance,
            autopilot=autopilot,
            speed=speed,
            camera=None,
            zenoh_endpoint=None,
            **kw,
        )
    )


class MavClient:
    """pymavlink over ``udpin:127.0.0.1:<remote port>``; waits with wall-clock timeouts."""

    def __init__(self, port: int, dialect: str = "common", source_system: int = 255) -> None:
        self.conn: Any = mavutil.mavlink_connection(
            f"udpin:127.0.0.1:{port}",
            source_system=source_system,
            source_component=190,
            dialect=dialect,
        )
        self.mod: Any = self.conn.mav  # the MAVLink object (encoders)
        self.m: Any = mavutil.mavlink  # the dialect module (constants)
        self._lock = threading.Lock()
        self._stream: threading.Thread | None = None
        self._stop = threading.Event()
        self.setpoint: Callable[[], None] | None = None
        self.last: dict[str, Any] = {}
        self.texts: list[str] = []  # every STATUSTEXT seen, whatever was waited for
        self._chunks: dict[tuple[int, int], str] = {}

    def close(self) -> None:
        self.stop_stream()
        self.conn.close()

    def __enter__(self) -> MavClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- receive -----------------------------------------------------------------------
    def recv(
        self,
        types: str | list[str] | None = None,
        timeout_s: float = 5.0,
        cond: Callable[[Any], bool] | None = None,
    ) -> Any:
        """The next message of ``types`` satisfying ``cond``; raises TimeoutError."""
        wanted = {types} if isinstance(types, str) else (set(types) if types is not None else None)
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                raise TimeoutError(f"no {types} (cond={cond is not None}) within {timeout_s} s")
            msg = self.conn.recv_match(blocking=True, timeout=min(left, 0.2))
            if msg is None:
                continue
            self._note(msg)
            if wanted is not None and msg.get_type() not in wanted:
                continue
            if cond is None or cond(msg):
                return msg

    def drain(self) -> None:
        """Drop everything queued, so the next message is fresh."""
        while (msg := self.conn.recv_match(blocking=False)) is not None:
            self._note(msg)

    def _note(self, msg: Any) -> None:
        self.last[msg.get_type()] = msg
        if msg.get_type() == "STATUSTEXT":
            # MAVLink 2 chunks (same id, chunk_seq 0, 1, ...) end with a chunk shorter than 50.
            key = (msg.get_srcSystem(), msg.id)
            text = self._chunks.pop(key, "") + msg.text if msg.id else msg.text
            if msg.id and len(msg.text) >= 50:
                self._chunks[key] = text
            else:
                self.texts.append(text)

    def said(self, fragment: str, timeout_s: float = 2.0) -> str:
        """A STATUSTEXT containing ``fragment``, already seen or arriving within the timeout."""
        deadline = time.monotonic() + timeout_s
        while True:
            for text in self.texts:
                if fragment in text:
                    return text
            if time.monotonic() > deadline:
                raise TimeoutError(f"no STATUSTEXT with {fragment!r}; seen {self.texts}")
            with contextlib.suppress(TimeoutError):
                self.recv("STATUSTEXT", timeout_s=0.2)

    def fresh(self, types: str, timeout_s: float = 2.0) -> Any:
        self.drain()
        return self.recv(types, timeout_s)

    def heartbeat(self, timeout_s: float = 5.0) -> Any:
        hb = self.recv(
            "HEARTBEAT",
            timeout_s,
            cond=lambda m: m.get_srcSystem() == 1 and m.get_srcComponent() == 1,
        )
        self.conn.target_system, self.conn.target_component = 1, 1
        return hb

    def wait(self, types: str | list[str], cond: Callable[[Any], bool], timeout_s: float) -> Any:
        return self.recv(types, timeout_s, cond)

    # --- send --------------------------------------------------------------------------
    def send(self, msg: Any) -> None:
        with self._lock:
            self.conn.mav.send(msg)

    def command(
        self, command: int, *params: float, timeout_s: float = 2.0, use_int: bool = False
    ) -> int:
        """COMMAND_LONG (or COMMAND_INT) to 1/1; returns the COMMAND_ACK result."""
        p = list(params) + [NAN] * (7 - len(params))
        if use_int:
            msg = self.mod.command_int_encode(
                1,
                1,
                0,
                command,
                0,
                0,
                p[0],
                p[1],
                p[2],
                p[3],
                int(p[4] if math.isfinite(p[4]) else 0),
                int(p[5] if math.isfinite(p[5]) else 0),
                p[6],
            )
        else:
            msg = self.mod.command_long_encode(1, 1, command, 0, *p)
        self.send(msg)
        ack = self.recv("COMMAND_ACK", timeout_s, cond=lambda m: m.command == command)
        assert ack.get_srcSystem() == 1 and ack.get_srcComponent() == 1
        assert ack.target_system == 255 and ack.target_component == 190
        return int(ack.result)

    def set_mode_px4(self, main: int, sub: int = 0, param1: float = 29.0) -> int:
        return self.command(self.m.MAV_CMD_DO_SET_MODE, param1, float(main), float(sub))

    def velocity_body(
        self,
        fwd: float,
        right: float,
        down: float,
        yaw_rate: float,
        frame: int = 8,
        type_mask: int = 0x05C7,
    ) -> Any:
        return self.mod.set_position_target_local_ned_encode(
            0, 1, 1, frame, type_mask, 0, 0, 0, fwd, right, down, 0, 0, 0, 0, yaw_rate
        )

    def start_stream(self, make_msg: Callable[[], Any], rate_hz: float = 20.0) -> None:
        """Send ``make_msg()`` at ``rate_hz`` of wall time until :meth:`stop_stream`."""
        self.stop_stream()
        self._stop.clear()

        def run() -> None:
            while not self._stop.is_set():
                self.send(make_msg())
                self._stop.wait(1.0 / rate_hz)

        self._stream = threading.Thread(target=run, name="setpoint-stream", daemon=True)
        self._stream.start()

    def stop_stream(self) -> None:
        self._stop.set()
        if self._stream is not None:
            self._stream.join(timeout=2.0)
            self._stream = None

    # --- telemetry helpers ---------------------------------------------------------------
    def position(self, timeout_s: float = 2.0) -> Any:
        """The current LOCAL_POSITION_NED (queued ones dropped first)."""
        return self.fresh("LOCAL_POSITION_NED", timeout_s)

    def run_for_sim_s(
        self, msg: Any, duration_s: float, then: Any, rate_hz: float = 50.0
    ) -> tuple[int, int]:
        """Stream ``msg`` for ``duration_s`` of sim time (read from telemetry), then ``then``.

        Returns the (start, end) ``time_boot_ms`` seen when the command switched.
        """
        self.send(msg)
        self.start_stream(lambda: msg, rate_hz)
        t0 = self.position().time_boot_ms
        end = self.wait(
            "LOCAL_POSITION_NED",
            lambda p: p.time_boot_ms - t0 >= duration_s * 1000,
            3 * duration_s + 5,
        )
        self.send(then)
        self.start_stream(lambda: then, rate_hz)
        return t0, end.time_boot_ms

    def custom_mode(self, hb: Any) -> tuple[int, int]:
        return (hb.custom_mode >> 16) & 0xFF, (hb.custom_mode >> 24) & 0xFF


def assert_released(ports: MavlinkPorts) -> None:
    """After a stopped sim: no simulator or stream thread alive, and its UDP ports free again."""
    alive = [
        t.name
        for t in threading.enumerate()
        if t.name in ("sitl", "setpoint-stream") and t.is_alive()
    ]
    assert not alive, f"threads still alive: {alive}"
    for host, port in (
        (ports.host, ports.api_local),
        (ports.host, ports.gcs_local),
        ("0.0.0.0", ports.api_remote),
    ):
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind((host, port))  # raises if a socket leaked
        finally:
            s.close()


@contextlib.contextmanager
def running(sim: Simulator, dialect: str = "common") -> Iterator[MavClient]:
    """``sim`` started, with a ground-station client on its API link that has heard a
    HEARTBEAT. On exit both stop, and the sim must have ended sound: no loop error, no
    internal error, its threads gone and its ports free."""
    client = MavClient(sim.ports.api_remote, dialect=dialect)
    sim.start()
    try:
        client.heartbeat(timeout_s=5.0)
        yield client
    finally:
        client.close()
        sim.stop()
    assert sim.error is None, f"sim loop died: {sim.error!r}"
    assert sim.endpoint.stats["internal_errors"] == 0
    assert_released(sim.ports)
