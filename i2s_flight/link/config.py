"""Zenoh session configuration. Loopback only and no multicast scouting by default."""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

DEFAULT_SIM_ENDPOINT = "tcp/127.0.0.1:7447"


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

    return zenoh.open(to_zenoh_config(settings))
