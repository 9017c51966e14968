"""A TCP link that the autopilot closes is said once, not once per read.

pymavlink's ``mavtcp`` prints ``EOF on TCP socket`` (or ``Connection reset or closed by
peer``) to stdout on every read after the peer has gone; the backend reads every 0.1 s
or faster, and a real ArduCopter's SITL being stopped printed 152,000 such lines in one
flight (issue 16 #8). The backend's own link-loss handling (no HEARTBEAT for 3 s) does
the rest; this only turns the noise into one log record per closed connection and stops
the read loop from spinning on a dead socket.
"""

from __future__ import annotations

import logging
import time
from typing import Any

log = logging.getLogger("i2s_flight.autopilot.mavlink")

#: After the peer closed, each read waits this long: the socket has nothing more to give.
CLOSED_READ_PAUSE_S = 0.1


class TcpClosed:
    """Says once that the autopilot closed or reset the TCP link; ``said`` tells the reader
    loop that a read error after it is the same event, not news."""

    def __init__(self, conn: Any, url: str) -> None:
        self.url, self.said = url, False
        conn.handle_eof = lambda: self._closed("the autopilot closed the TCP connection")
        conn.handle_disconnect = lambda: self._closed("the TCP connection was reset")

    def _closed(self, why: str) -> None:
        if not self.said:
            self.said = True
            log.warning("autopilot link %s: %s; no more data will come on it", self.url, why)
        time.sleep(CLOSED_READ_PAUSE_S)  # on the reader thread: no busy loop on a dead socket
