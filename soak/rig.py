"""The test rig around the app: the lockstep SITL, the fault proxy, the ground station.

1. Start the embedded SITL (``python -m sitl --lockstep``, its own process) on a free PX4
   instance in 210-219 (:data:`INSTANCES`) and a free Zenoh TCP port in 19500-19599.
2. Bind the fault proxy where the shim sends its API link (``api_remote``), forwarding to
   the app's ``udpin`` port; the proxy's own and the app's ports are in 19500-19599.
3. Bind the ground-station monitor where the shim sends its GCS link (``gcs_remote``).
4. Open the app's Zenoh session and follow the simulator's clock (``i2s/<v>/clock``).
"""

from __future__ import annotations

import contextlib
import json
import math
import socket
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from i2s_flight.app.embedded import free_tcp_port
from i2s_flight.app.embedded_sitl import EmbeddedSitl, SitlOptions, free_instance
from i2s_flight.app.wiring import FlightEnv, world_info
from i2s_flight.link import keys
from i2s_flight.link.config import ZenohSettings, open_session
from sitl.mavlink_px4 import MavlinkPorts
from soak.gcs import GcsMonitor
from soak.jsonl import JsonlWriter
from soak.proxy import UdpFaultProxy

INSTANCES = (210, 220)  # PX4 SITL instances the soak may use (stop exclusive)
UDP_PORTS = (19500, 19600)  # the soak's own UDP (and Zenoh TCP) ports
VEHICLE = "uav0"


def free_udp_port(start: int, stop: int, taken: set[int] | None = None) -> int:
    for port in range(start, stop):
        if taken and port in taken:
            continue
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
            try:
                s.bind(("127.0.0.1", port))
            except OSError:
                continue
            return port
    raise RuntimeError(f"no free UDP port on 127.0.0.1 in {start}..{stop - 1}")


class SoakSitl(EmbeddedSitl):
    """The embedded SITL on the soak's instances and Zenoh ports."""

    def __init__(self, options: SitlOptions, record_path: Path) -> None:
        super().__init__(options, record_path)
        self.new_ports()

    def new_ports(self) -> None:
        self.instance = free_instance(*INSTANCES)
        self.zenoh_endpoint = f"tcp/127.0.0.1:{free_tcp_port(*UDP_PORTS)}"

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None and self._proc.poll() is None else None


class SimClock:
    """The simulator's time from its Zenoh clock topic (NaN until the first sample)."""

    def __init__(self, session: Any, vehicle: str = VEHICLE) -> None:
        self.t_s = math.nan
        self._sub = session.declare_subscriber(keys.clock(vehicle), self._on)

    def _on(self, sample: Any) -> None:
        with contextlib.suppress(ValueError, KeyError, TypeError):
            self.t_s = float(json.loads(sample.payload.to_bytes())["t_s"])

    def __call__(self) -> float:
        return self.t_s

    def close(self) -> None:
        self._sub.undeclare()


@dataclass
class Rig:
    sitl: SoakSitl
    session: Any
    clock: SimClock
    proxy: UdpFaultProxy
    gcs: GcsMonitor
    app_url: str
    door: dict[str, Any]
    #: The room's walls, axis-aligned (NED): (north, east) minimum and maximum.
    bounds_ned_m: tuple[tuple[float, float], tuple[float, float]] | None = None

    @property
    def door_center_ned_m(self) -> np.ndarray:
        return np.asarray(self.door.get("center_ned_m", [3.0, 0.0, -1.0]), dtype=float)

    @property
    def door_normal_ne(self) -> np.ndarray:
        """The door's normal, horizontal (north, east), unit length."""
        n = np.asarray(self.door.get("normal_ned", [1.0, 0.0, 0.0]), dtype=float)[:2]
        return n / np.linalg.norm(n)

    @classmethod
    async def start(
        cls, *, seed: int, size: int, fps: float, out: Path, gcslog: JsonlWriter
    ) -> Rig:
        sitl = SoakSitl(
            SitlOptions(world="door-easy", seed=seed, width=size, height=size, rate_hz=fps),
            record_path=out / "judge.json",
        )
        sitl.start()
        session = proxy = gcs = clock = None
        try:
            ports = MavlinkPorts.for_instance(sitl.instance)
            app_port = free_udp_port(*UDP_PORTS)
            facing_port = free_udp_port(*UDP_PORTS, taken={app_port})
            proxy = UdpFaultProxy(
                shim_facing=("127.0.0.1", ports.api_remote),
                shim_addr=("127.0.0.1", ports.api_local),
                app_facing=("127.0.0.1", facing_port),
                app_addr=("127.0.0.1", app_port),
                seed=seed,
            )
            await proxy.start()
            gcs = GcsMonitor(
                ("127.0.0.1", ports.gcs_remote), ("127.0.0.1", ports.gcs_local), gcslog
            )
            gcs.start()
            session = open_session(ZenohSettings.client(sitl.zenoh_endpoint))
            clock = SimClock(session)
            world = world_info(FlightEnv(session=session))
            door = world.get("door") or {}
            lo, hi = world.get("bounds_min_ned_m"), world.get("bounds_max_ned_m")
            bounds = (
                ((float(lo[0]), float(lo[1])), (float(hi[0]), float(hi[1])))
                if lo is not None and hi is not None
                else None
            )
            gcslog.write(
                "sitl_start", pid=sitl.pid, instance=sitl.instance, zenoh=sitl.zenoh_endpoint
            )
            return cls(
                sitl, session, clock, proxy, gcs, f"udpin://0.0.0.0:{app_port}", door, bounds
            )
        except BaseException:
            for part in (clock, gcs):
                if part is not None:
                    part.close()
            if proxy is not None:
                await proxy.close()
            if session is not None:
                session.close()
            sitl.stop()
            raise

    async def stop(self) -> None:
        self.clock.close()
        self.session.close()
        await self.proxy.close()
        self.gcs.close()
        self.sitl.stop()
