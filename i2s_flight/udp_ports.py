"""Whether UDP ports are free on this machine (a bind test), for picking a SITL instance.

One helper for the SITL's own ``--instance`` suggestion and the app's embedded SITL, so
both judge "free" the same way: every port binds on all interfaces.
"""

from __future__ import annotations

import socket
from collections.abc import Iterable


def udp_ports_free(ports: Iterable[int]) -> bool:
    """True when each port binds (and is released at once) on 0.0.0.0."""
    for port in ports:
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("0.0.0.0", port))
            except OSError:
                return False
    return True
