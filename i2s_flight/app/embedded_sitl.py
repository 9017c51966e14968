"""The embedded SITL: ``i2s-flight mission`` without ``--connect`` starts the shim in its own
process (so it never competes with the app for the GIL) and flies there.

1. Pick a free PX4 instance (its UDP ports) and a free TCP port for Zenoh on loopback.
2. Start ``python -m sitl`` in lockstep and wait for its READY line.
3. Hand out the MAVSDK-style URL and the Zenoh endpoint; stop it with SIGINT at the end
   and read the judge's record.

Starting, retrying on taken ports and stopping are :class:`~i2s_flight.app.embedded.EmbeddedProcess`'s.
"""

from __future__ import annotations

import json
import logging
import os
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from i2s_flight.app.embedded import EmbeddedProcess, PortTaken, free_tcp_port
from i2s_flight.udp_ports import PX4_API_REMOTE, first_free_px4_instance

log = logging.getLogger(__name__)

#: ``I2S_SITL_INSTANCES=150-159`` keeps the embedded SITL to those instances (a test suite
#: that owns a port range); by default any free one in 1..99.
INSTANCES_ENV = "I2S_SITL_INSTANCES"


def free_instance(start: int = 1, stop: int = 100) -> int:
    """A PX4 SITL instance whose four UDP ports are all free (instance 0 is left to a real
    PX4 SITL or a user's own shim)."""
    found = first_free_px4_instance(start, stop)
    if found is not None:
        return found
    raise RuntimeError(
        f"no free PX4 SITL instance in {start}..{stop - 1}: UDP ports 14540+i etc. all taken"
    )


def _instance_range() -> tuple[int, int]:
    """(start, stop) from ``$I2S_SITL_INSTANCES`` ("150-159"), else (1, 100)."""
    text = os.environ.get(INSTANCES_ENV, "").strip()
    if not text:
        return 1, 100
    first, _, last = text.partition("-")
    try:
        start, stop = int(first), int(last or first) + 1
    except ValueError:
        raise ValueError(
            f"${INSTANCES_ENV}: expected FIRST-LAST, e.g. 150-159; got {text!r}"
        ) from None
    if not 0 <= start < stop <= 1000:  # SimConfig.instance's range
        raise ValueError(f"${INSTANCES_ENV}: expected 0 <= FIRST <= LAST < 1000; got {text!r}")
    return start, stop


class SitlPortTaken(PortTaken):
    """The embedded SITL could not bind its ports (another process took them first)."""


@dataclass
class SitlOptions:
    world: str = "door"
    seed: int = 0
    autopilot: str = "px4"
    lockstep: bool = True
    speed: float = 1.0
    deterministic: bool = False  # deterministic lockstep (sitl --deterministic)
    privileged: bool = True  # False: sitl --no-privileged (camera and MAVLink only)
    width: int = 256
    height: int = 256
    rate_hz: float = 30.0
    pitch_up_deg: float = 0.0
    # MAVLink 2 signing: the SITL reads the same key as the app, from the file or from the
    # variable (inherited), never from its command line (``ps`` shows that to every user).
    mavlink_key_file: Path | None = None
    mavlink_key_env: str | None = None


class EmbeddedSitl(EmbeddedProcess):
    what = "SITL"
    ready_prefix = "SITL READY"
    port_taken = SitlPortTaken

    def __init__(self, options: SitlOptions, record_path: Path) -> None:
        super().__init__()
        self.options = options
        self.record_path = record_path
        self.instance = free_instance(*_instance_range())
        self.zenoh_endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"

    @property
    def url(self) -> str:
        return f"udpin://0.0.0.0:{PX4_API_REMOTE + self.instance}"

    def new_ports(self) -> None:
        self.instance = free_instance(*_instance_range())
        self.zenoh_endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"

    def command(self) -> list[str]:
        o = self.options
        cmd = [
            sys.executable,
            "-m",
            "sitl",
            "--world",
            o.world,
            "--seed",
            str(o.seed),
            "--autopilot",
            o.autopilot,
            "--instance",
            str(self.instance),
            "--zenoh",
            self.zenoh_endpoint,
            "--camera-size",
            f"{o.width}x{o.height}",
            "--camera-rate",
            str(o.rate_hz),
            "--camera-pitch-deg",
            str(o.pitch_up_deg),
            "--record",
            str(self.record_path),
            "--parent-pid",
            str(os.getpid()),
        ]
        if o.mavlink_key_file is not None:
            cmd += ["--mavlink-key-file", str(o.mavlink_key_file.resolve())]
        if o.mavlink_key_env is not None:
            cmd += ["--mavlink-key-env", o.mavlink_key_env]
        if not o.privileged:
            cmd.append("--no-privileged")
        if o.deterministic:
            return [*cmd, "--deterministic"]
        return cmd + (["--lockstep"] if o.lockstep else ["--speed", str(o.speed)])

    def outcome(self) -> dict[str, Any] | None:
        """The judge's record, if the episode ended (crossed, collision, ...)."""
        try:
            return dict(json.loads(self.record_path.read_text()))
        except (OSError, ValueError):
            return None

    def __enter__(self) -> EmbeddedSitl:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
