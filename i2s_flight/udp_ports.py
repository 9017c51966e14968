"""Whether UDP ports are free on this machine (a bind test), and the first PX4 SITL
instance whose ports all are.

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


#: PX4 SITL's per-instance UDP ports: instance ``n`` adds ``n`` to each (API remote and
#: local, ground station remote and local; sitl.mavlink_px4.MavlinkPorts).
PX4_API_REMOTE = 14540  # where the app listens for instance 0 (udpin://0.0.0.0:14540)
PX4_SITL_BASE_PORTS = (PX4_API_REMOTE, 14580, 14550, 18570)


def px4_sitl_ports(instance: int) -> tuple[int, ...]:
    return tuple(port + instance for port in PX4_SITL_BASE_PORTS)


def first_free_px4_instance(start: int, stop: int) -> int | None:
    """The first instance in ``start..stop-1`` whose four UDP ports are free, or None."""
    return next((n for n in range(start, stop) if udp_ports_free(px4_sitl_ports(n))), None)
