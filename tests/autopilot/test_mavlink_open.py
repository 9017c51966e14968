"""Opening a MAVLink TCP link (issue 18, case 5): no pymavlink "sleeping" lines, no baud
rate in a TCP error, and an autopilot that starts listening late is still reached."""

from __future__ import annotations

import asyncio
import socket
import threading
import time

import pytest

from i2s_flight.autopilot.base import AutopilotError
from i2s_flight.autopilot.mavlink import MavlinkAutopilot


def _free_port() -> int:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = int(s.getsockname()[1])
    s.close()
    return port


def test_a_refused_tcp_link_is_one_clean_error(capfd: pytest.CaptureFixture[str]) -> None:
    port = _free_port()
    ap = MavlinkAutopilot(f"tcpout://127.0.0.1:{port}")
    t0 = time.monotonic()
    with pytest.raises(AutopilotError) as err:
        asyncio.run(ap.connect(timeout_s=1.5))
    assert time.monotonic() - t0 < 5.0
    assert "Connection refused" in str(err.value) and "baud" not in str(err.value)
    out = capfd.readouterr()
    assert "sleeping" not in out.out + out.err


def test_a_tcp_autopilot_that_listens_late_is_reached() -> None:
    port = _free_port()
    server = socket.socket()
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    accepted: list[socket.socket] = []

    def listen_late() -> None:
        time.sleep(1.0)
        server.bind(("127.0.0.1", port))
        server.listen(1)
        conn, _ = server.accept()
        accepted.append(conn)

    th = threading.Thread(target=listen_late, daemon=True)
    th.start()
    ap = MavlinkAutopilot(f"tcpout://127.0.0.1:{port}")
    device, baud = ap.url.pymavlink
    conn = ap._open(device, baud, time.monotonic() + 10.0)
    try:
        th.join(5.0)
        assert accepted, "the link never reached the late listener"
    finally:
        conn.close()
        for c in accepted:
            c.close()
        server.close()


def test_waiting_on_udpin_says_what_for_and_where(caplog: pytest.LogCaptureFixture) -> None:
    from i2s_flight.autopilot.base import ConnectionTimeout

    port = _free_port()
    ap = MavlinkAutopilot(f"udpin://127.0.0.1:{port}")
    with (
        caplog.at_level("INFO", logger="i2s_flight.autopilot.mavlink"),
        pytest.raises(ConnectionTimeout),
    ):
        asyncio.run(ap.connect(timeout_s=0.5))
    said = [r.getMessage() for r in caplog.records if "waiting up to" in r.getMessage()]
    assert said and f"udpin://127.0.0.1:{port}" in said[0] and "HEARTBEAT" in said[0]


def test_an_autopilot_that_closes_its_tcp_link_is_one_log_line(
    capfd: pytest.CaptureFixture[str], caplog: pytest.LogCaptureFixture
) -> None:
    """Issue 16 #8: pymavlink printed ``EOF on TCP socket`` 152,000 times after ArduCopter's
    SITL closed the link; it must be one line in our log, and the link reads as lost."""
    from pymavlink.dialects.v20 import ardupilotmega as m2

    server = socket.socket()
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = int(server.getsockname()[1])

    def autopilot_that_quits() -> None:
        conn, _ = server.accept()
        mav = m2.MAVLink(None, srcSystem=1, srcComponent=1)
        for _ in range(5):  # an ArduCopter HEARTBEAT, then the socket closes
            hb = mav.heartbeat_encode(
                m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_ARDUPILOTMEGA, 81, 0, m2.MAV_STATE_STANDBY
            )
            conn.sendall(hb.pack(mav))
            time.sleep(0.1)
        conn.close()

    th = threading.Thread(target=autopilot_that_quits, daemon=True)
    th.start()

    async def fly() -> float:
        ap = MavlinkAutopilot(f"tcp:127.0.0.1:{port}")  # pymavlink's spelling (issue 16 #4)
        try:
            await ap.connect(timeout_s=5.0)
            await asyncio.sleep(4.0)  # past the close and past the link timeout
            return ap.telemetry().heartbeat_age_s
        finally:
            await ap.close()

    with caplog.at_level("WARNING", logger="i2s_flight.autopilot.mavlink"):
        heartbeat_age_s = asyncio.run(fly())
    th.join(2.0)
    server.close()
    out = capfd.readouterr()
    assert "EOF on TCP" not in out.out + out.err, (out.out + out.err)[:300]
    said = [r.getMessage() for r in caplog.records if f"127.0.0.1:{port}" in r.getMessage()]
    assert len(said) == 1, said[:3]  # closed or reset, whichever the socket saw first
    assert "TCP connection" in said[0] and f"tcpout://127.0.0.1:{port}" in said[0]
    assert heartbeat_age_s > 3.0  # the link reads as lost, for the runtime to act on
