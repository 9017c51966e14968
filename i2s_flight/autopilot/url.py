"""Autopilot connection strings, parsed and validated in one place.

The accepted forms are MAVSDK's, so one string works for every backend:

==========================================  ===================================  ======================
connection string                           meaning                              pymavlink form
==========================================  ===================================  ======================
``udpin://0.0.0.0:14540``                   listen; the autopilot talks first    ``udpin:0.0.0.0:14540``
``udpout://192.168.1.10:14550``             send to a listening autopilot        ``udpout:host:port``
``tcp://127.0.0.1:5760`` (``tcpout://``)    connect to a TCP server (SITL)       ``tcp:host:port``
``tcpin://0.0.0.0:5760``                    accept one TCP client                ``tcpin:host:port``
``serial:///dev/ttyACM0:921600``            serial port and baud (57600 if none) ``/dev/ttyACM0`` + baud
==========================================  ===================================  ======================

Plain ``udp://`` is deprecated in MAVSDK and rejected here with the replacement it meant.
pymavlink's own forms (``tcp:127.0.0.1:5760``, ``udpin:0.0.0.0:14550``, ``udp:...`` =
listen, as MAVProxy, ArduPilot's docs and its SITL write them) are accepted with
pymavlink's meaning; a bare ``HOST:PORT`` is refused with the two spellings it may mean.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Literal

Scheme = Literal["udpin", "udpout", "tcpout", "tcpin", "serial"]

DEFAULT_BAUD = 57600
_NETWORK_SCHEMES: dict[str, Scheme] = {
    "udpin": "udpin",
    "udpout": "udpout",
    "tcp": "tcpout",
    "tcpout": "tcpout",
    "tcpin": "tcpin",
}
SCHEMES = (*_NETWORK_SCHEMES, "serial")
"""Every scheme :func:`parse_url` accepts (``tcp`` is ``tcpout``), for error messages."""
_EXAMPLES = (
    "udpin://0.0.0.0:14540, udpout://host:14540, tcpout://host:5760, tcpin://0.0.0.0:5760, "
    "serial:///dev/ttyACM0:921600"
)
EXPECTED = f"scheme://address with scheme {', '.join(SCHEMES)} (e.g. {_EXAMPLES})"
"""What a connection string looks like, for the error messages of the callers."""
# pymavlink's prefixes (MAVProxy and ArduPilot docs spell URLs so) -> the scheme they mean:
# ``udp:`` and a bare ``host:port`` listen, ``tcp:`` connects out.
_PYMAVLINK_PREFIXES: dict[str, Scheme] = {
    "udp": "udpin",
    "udpin": "udpin",
    "udpout": "udpout",
    "udpbcast": "udpout",
    "tcp": "tcpout",
    "tcpout": "tcpout",
    "tcpin": "tcpin",
}
_HOST_RE = re.compile(r"^[A-Za-z0-9._\-]+$")


class ConnectionUrlError(ValueError):
    """A connection string that cannot be used; the message quotes it and says what was expected.

    ``url`` is the string and ``reason`` the message without the leading
    ``connection string URL:``, for callers that name the option it came from."""

    def __init__(self, url: object, reason: str) -> None:
        super().__init__(f"connection string {url!r}: {reason}")
        self.url = url
        self.reason = reason

    def __reduce__(self) -> tuple[type[ConnectionUrlError], tuple[object, str]]:
        return type(self), (self.url, self.reason)  # picklable (worker processes)


@dataclass(frozen=True)
class ConnectionUrl:
    """A validated connection: network (``host``, ``port``) or serial (``path``, ``baud``)."""

    scheme: Scheme
    host: str = ""
    port: int = 0
    path: str = ""
    baud: int = 0

    @property
    def mavsdk(self) -> str:
        """The canonical MAVSDK connection string."""
        if self.scheme == "serial":
            return f"serial://{self.path}:{self.baud}"
        return f"{self.scheme}://{self.host}:{self.port}"

    @property
    def pymavlink(self) -> tuple[str, int]:
        """``(device, baud)`` for ``pymavlink.mavutil.mavlink_connection(device, baud=baud)``."""
        if self.scheme == "serial":
            return self.path, self.baud
        prefix = "tcp" if self.scheme == "tcpout" else self.scheme
        return f"{prefix}:{self.host}:{self.port}", DEFAULT_BAUD

    @property
    def listens(self) -> bool:
        """True when the autopilot has to talk first (we bind and wait)."""
        return self.scheme in ("udpin", "tcpin")

    def __str__(self) -> str:
        return self.mavsdk


def parse_url(url: str | ConnectionUrl) -> ConnectionUrl:
    """Parse and validate a MAVSDK-style connection string (see the module doc for the forms)."""
    if isinstance(url, ConnectionUrl):
        return url
    if not isinstance(url, str) or not url.strip():
        raise ConnectionUrlError(url, f"expected {EXPECTED}")
    text = url.strip()
    scheme, sep, rest = text.partition("://")
    if not sep:
        pymavlink = _pymavlink_form(text)
        if pymavlink is None:
            raise ConnectionUrlError(url, _missing_scheme_separator(text))
        scheme, rest = pymavlink
    scheme = scheme.lower()
    if scheme == "udp":
        raise ConnectionUrlError(
            url,
            "plain udp:// is deprecated and ambiguous; write udpin://0.0.0.0:PORT to listen "
            "(PX4 SITL talks first) or udpout://HOST:PORT to send",
        )
    if scheme in ("serial", "serial_flowcontrol"):
        return _parse_serial(url, rest)
    if scheme not in _NETWORK_SCHEMES:
        raise ConnectionUrlError(url, f"unknown scheme {scheme!r}; expected {EXPECTED}")
    host, colon, port_text = rest.rpartition(":")
    if not colon:
        raise ConnectionUrlError(url, f"expected {scheme}://HOST:PORT, got no ':PORT'")
    if not host:
        raise ConnectionUrlError(
            url,
            f"expected {scheme}://HOST:PORT with a host (0.0.0.0 to listen on every "
            f"interface), got an empty host",
        )
    if not _HOST_RE.match(host):
        raise ConnectionUrlError(url, f"host {host!r} is not a hostname or IPv4 address")
    return ConnectionUrl(_NETWORK_SCHEMES[scheme], host=host, port=_port(url, port_text))


def _pymavlink_form(text: str) -> tuple[str, str] | None:
    """pymavlink's ``PREFIX:HOST:PORT`` (``tcp:127.0.0.1:5760``, as MAVProxy, ArduPilot's docs
    and its SITL banner write it) as (scheme, ``HOST:PORT``); None for anything else.

    Users paste these from ArduPilot's own output (issue 16: a traceback there), and each
    prefix has one meaning in pymavlink, so they are accepted, not only explained."""
    prefix, _, rest = text.partition(":")
    meant = _PYMAVLINK_PREFIXES.get(prefix.lower())
    if meant is None or not re.match(r"^[^:/]*:[^:]*$", rest):
        return None
    return meant, rest


def _missing_scheme_separator(text: str) -> str:
    """The reason for a string without ``://``, with the spelling it meant where that is
    clear: pymavlink's ``tcp:HOST:PORT`` is ``tcpout://HOST:PORT``, a bare ``HOST:PORT``
    listens (``udpin://``) or sends (``udpout://``)."""
    prefix, _, rest = text.partition(":")
    meant = _PYMAVLINK_PREFIXES.get(prefix.lower())
    if meant is not None and rest:
        return (
            f"pymavlink style without HOST:PORT; expected {prefix}:HOST:PORT or {meant}://HOST:PORT"
        )
    if re.match(r"^[A-Za-z0-9._\-]+:\d+$", text):
        return (
            f"missing the scheme; write udpin://{text} to listen (the autopilot talks first) "
            f"or udpout://{text} to send"
        )
    if text.startswith("/"):
        return f"missing the scheme; write serial://{text} for a serial port"
    return f"missing '://'; expected {EXPECTED}"


def _port(url: str, text: str) -> int:
    if not text.isdigit():
        raise ConnectionUrlError(url, f"port {text!r} is not a number")
    port = int(text)
    if not 1 <= port <= 65535:
        raise ConnectionUrlError(url, f"port {port} outside 1..65535")
    return port


def _parse_serial(url: str, rest: str) -> ConnectionUrl:
    """``PATH[:BAUD]``: a trailing ``:digits`` is the baud; any other colon belongs to the path
    (``/dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0-port0``)."""
    path, baud = rest, DEFAULT_BAUD
    head, colon, tail = rest.rpartition(":")
    if colon and tail.isdigit():
        path, baud = head, int(tail)
    elif colon and not tail:
        raise ConnectionUrlError(url, "empty baud rate after the last ':'")
    if not path:
        raise ConnectionUrlError(
            url, "expected serial:///dev/ttyACM0:921600 (a device path), got an empty path"
        )
    if baud <= 0:
        raise ConnectionUrlError(url, f"baud rate must be > 0, got {baud}")
    return ConnectionUrl("serial", path=path, baud=baud)
