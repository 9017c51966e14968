"""Connection strings: the MAVSDK forms we accept, their pymavlink mapping, and clear errors."""

from __future__ import annotations

import pickle

import pytest

from i2s_flight.autopilot import AUTOPILOTS, ConnectionUrlError, open_autopilot, parse_url


@pytest.mark.parametrize(
    ("url", "mavsdk", "pymavlink", "listens"),
    [
        ("udpin://0.0.0.0:14540", "udpin://0.0.0.0:14540", ("udpin:0.0.0.0:14540", 57600), True),
        (
            "udpout://192.168.1.10:14550",
            "udpout://192.168.1.10:14550",
            ("udpout:192.168.1.10:14550", 57600),
            False,
        ),
        ("tcp://127.0.0.1:5760", "tcpout://127.0.0.1:5760", ("tcp:127.0.0.1:5760", 57600), False),
        (
            "tcpout://sitl.local:5760",
            "tcpout://sitl.local:5760",
            ("tcp:sitl.local:5760", 57600),
            False,
        ),
        ("tcpin://0.0.0.0:5760", "tcpin://0.0.0.0:5760", ("tcpin:0.0.0.0:5760", 57600), True),
        (
            "serial:///dev/ttyACM0:921600",
            "serial:///dev/ttyACM0:921600",
            ("/dev/ttyACM0", 921600),
            False,
        ),
        ("serial:///dev/ttyUSB1", "serial:///dev/ttyUSB1:57600", ("/dev/ttyUSB1", 57600), False),
        ("  UDPIN://0.0.0.0:14541 ", "udpin://0.0.0.0:14541", ("udpin:0.0.0.0:14541", 57600), True),
        (
            "serial:///dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0:115200",
            "serial:///dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0:115200",
            ("/dev/serial/by-path/pci-0000:00:14.0-usb-0:1:1.0", 115200),
            False,
        ),
    ],
)
def test_good_urls(url: str, mavsdk: str, pymavlink: tuple[str, int], listens: bool) -> None:
    parsed = parse_url(url)
    assert parsed.mavsdk == mavsdk
    assert parsed.pymavlink == pymavlink
    assert parsed.listens is listens
    assert parse_url(parsed.mavsdk) == parsed  # the canonical form round-trips
    assert parse_url(parsed) is parsed


@pytest.mark.parametrize(
    ("url", "mavsdk"),
    [
        # As ArduPilot's SITL prints it and MAVProxy takes it (issue 16: a traceback once).
        ("tcp:127.0.0.1:5760", "tcpout://127.0.0.1:5760"),
        ("tcpin:0.0.0.0:5760", "tcpin://0.0.0.0:5760"),
        ("udpin:0.0.0.0:14540", "udpin://0.0.0.0:14540"),
        ("udp:0.0.0.0:14550", "udpin://0.0.0.0:14550"),  # pymavlink's udp: listens
        ("udpout:10.0.0.2:14550", "udpout://10.0.0.2:14550"),
        ("TCP:sitl.local:5760", "tcpout://sitl.local:5760"),
    ],
)
def test_pymavlink_spellings_mean_what_pymavlink_means(url: str, mavsdk: str) -> None:
    parsed = parse_url(url)
    assert parsed.mavsdk == mavsdk
    assert parse_url(parsed.mavsdk) == parsed


@pytest.mark.parametrize(
    ("url", "says"),
    [
        ("", "expected scheme://address with scheme udpin, udpout, tcp, tcpout, tcpin, serial"),
        ("udp://:14540", "deprecated"),
        ("localhost:14540", "write udpin://localhost:14540 to listen"),
        ("tcp:127.0.0.1", "expected tcp:HOST:PORT or tcpout://HOST:PORT"),
        ("tcp:/dev/ttyACM0", "expected tcp:HOST:PORT"),
        ("/dev/ttyACM0", "write serial:///dev/ttyACM0 for a serial port"),
        ("http://host:80", "unknown scheme 'http'"),
        ("udpin://0.0.0.0", "no ':PORT'"),
        ("udpin://:14540", "empty host"),
        ("udpout://host:port", "port 'port' is not a number"),
        ("udpout://host:0", "outside 1..65535"),
        ("udpout://host:70000", "outside 1..65535"),
        ("tcp://bad host:5760", "not a hostname"),
        ("serial://", "empty path"),
        ("serial://:57600", "empty path"),
        ("serial:///dev/ttyACM0:", "empty baud"),
        ("serial:///dev/ttyACM0:0", "baud rate must be > 0"),
    ],
)
def test_bad_urls_name_the_problem(url: str, says: str) -> None:
    with pytest.raises(ConnectionUrlError) as info:
        parse_url(url)
    assert says in str(info.value)
    assert str(info.value) == f"connection string {url!r}: {info.value.reason}"
    assert isinstance(info.value, ValueError)
    again = pickle.loads(pickle.dumps(info.value))  # crosses to worker processes intact
    assert str(again) == str(info.value) and again.reason == info.value.reason


def test_open_autopilot_validates_before_any_io() -> None:
    assert AUTOPILOTS.names() == ["mavlink", "mavsdk"]
    with pytest.raises(ConnectionUrlError):
        open_autopilot("mavlink", "udp://:14540")
    with pytest.raises(KeyError, match="known: mavlink, mavsdk"):
        open_autopilot("dronekit", "udpin://0.0.0.0:14540")
    with pytest.raises(ValueError, match="dialect"):
        open_autopilot("mavlink", "udpin://0.0.0.0:14540", dialect="inav")
    ap = open_autopilot("mavlink", "udpin://0.0.0.0:14540", dialect="ardupilot")
    assert ap.name == "mavlink"
    assert str(ap.url) == "udpin://0.0.0.0:14540"  # type: ignore[attr-defined]
