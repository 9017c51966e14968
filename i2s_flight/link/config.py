"""Zenoh session configuration. Loopback only and no multicast scouting by default.

A listen endpoint off the loopback interface must be ``tls/`` or ``quic/`` (with TLS
certificates in ``extra``, see :mod:`i2s_flight.link.security`): plaintext Zenoh reachable
from other machines would let anyone on the network command the vehicle. ``insecure=True``
(the CLIs' ``--insecure``) allows it anyway, for a closed bench network.
"""

from __future__ import annotations

import ipaddress
import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

log = logging.getLogger(__name__)

DEFAULT_SIM_ENDPOINT = "tcp/127.0.0.1:7447"
#: Link protocols that encrypt (they need TLS certificates).
ENCRYPTED_PROTOCOLS = ("tls", "quic")
#: Link protocols that never leave the machine.
LOCAL_PROTOCOLS = ("unixsock-stream", "unixpipe", "shm")


def endpoint_host(endpoint: str) -> tuple[str, str]:
    """``"tcp/[::1]:7447#iface=lo"`` -> ``("tcp", "::1")``."""
    proto, _, rest = endpoint.partition("/")
    address = rest.split("?", 1)[0].split("#", 1)[0]
    host = address.rsplit(":", 1)[0] if ":" in address else address
    return proto, host.strip("[]")


def is_loopback(endpoint: str) -> bool:
    """Whether an endpoint stays on this machine (loopback address, localhost, a pipe)."""
    proto, host = endpoint_host(endpoint)
    if proto in LOCAL_PROTOCOLS or host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False  # a host name: it may resolve anywhere


@dataclass(frozen=True)
class ZenohSettings:
    """How a process joins the Zenoh network.

    ``listen`` and ``connect`` are Zenoh endpoints (``tcp/127.0.0.1:7447``). A simulator
    or agent listens; clients connect to it. ``extra`` holds raw json5 config entries
    (e.g. TLS) keyed by config path.
    """

    mode: str = "peer"
    listen: Sequence[str] = ()
    connect: Sequence[str] = ()
    multicast_scouting: bool = False
    extra: dict[str, Any] = field(default_factory=dict)
    insecure: bool = False  # allow a plaintext listen endpoint off loopback

    def __post_init__(self) -> None:
        if self.mode not in ("peer", "client", "router"):
            raise ValueError(
                f"ZenohSettings.mode: expected peer, client or router, got {self.mode!r}"
            )
        for name in ("listen", "connect"):
            for ep in getattr(self, name):
                if "/" not in ep:
                    raise ValueError(
                        f"ZenohSettings.{name}: endpoint {ep!r} is not of the form proto/host:port"
                    )
        tls_listen = bool(self.extra.get("transport/link/tls/listen_certificate"))
        for ep in self.listen:
            proto, _ = endpoint_host(ep)
            if proto in ENCRYPTED_PROTOCOLS and not tls_listen and "#" not in ep:
                raise ValueError(
                    f"ZenohSettings.listen: {ep!r} needs a TLS certificate and key to listen "
                    "with (tls: {cert: ..., key: ...}, see docs/security.md)"
                )
            if proto not in ENCRYPTED_PROTOCOLS and not is_loopback(ep) and not self.insecure:
                raise ValueError(
                    f"ZenohSettings.listen: {ep!r} would take plaintext Zenoh from other "
                    "machines; listen on tls/HOST:PORT with a TLS config (docs/security.md), "
                    "or on 127.0.0.1, or pass --insecure"
                )

    @classmethod
    def server(cls, endpoint: str = DEFAULT_SIM_ENDPOINT) -> ZenohSettings:
        return cls(listen=(endpoint,))

    @classmethod
    def client(cls, endpoint: str = DEFAULT_SIM_ENDPOINT) -> ZenohSettings:
        return cls(connect=(endpoint,))


def to_zenoh_config(settings: ZenohSettings) -> Any:
    import zenoh

    c = zenoh.Config()
    c.insert_json5("mode", json.dumps(settings.mode))
    # An explicit empty listen list keeps a peer from binding every interface.
    c.insert_json5("listen/endpoints", json.dumps(list(settings.listen)))
    c.insert_json5("connect/endpoints", json.dumps(list(settings.connect)))
    c.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
    for key, value in settings.extra.items():
        c.insert_json5(key, json.dumps(value))
    return c


def open_session(settings: ZenohSettings) -> Any:
    import zenoh

    for ep in settings.connect:
        if endpoint_host(ep)[0] not in ENCRYPTED_PROTOCOLS and not is_loopback(ep):
            log.warning("zenoh: connecting to %s in plaintext (use tls/ off this machine)", ep)

    return zenoh.open(to_zenoh_config(settings))
