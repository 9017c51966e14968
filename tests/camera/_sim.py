"""A real SITL simulator with its camera on Zenoh, for the camera and foresight tests.

Ports: Zenoh TCP 17700-17799 and MAVLink instances 130-149 belong to these tests.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

from sitl.camera import CameraSpec
from sitl.sim import SimConfig, Simulator

VEHICLE = "uav7"
CAMERA = "front"


def endpoint(port: int) -> str:
    assert 17700 <= port <= 17799, port
    return f"tcp/127.0.0.1:{port}"


@contextmanager
def running_sim(
    port: int,
    instance: int,
    *,
    seed: int = 3,
    world: str = "door-easy",
    width: int = 64,
    height: int = 48,
    rate_hz: float = 20.0,
    start: bool = True,
    **config: Any,
) -> Iterator[Simulator]:
    """A door-world simulator serving ``endpoint(port)``; running unless ``start=False``."""
    assert 130 <= instance <= 149, instance
    sim = Simulator(
        SimConfig(
            world=world,
            seed=seed,
            instance=instance,
            zenoh_endpoint=endpoint(port),
            vehicle_name=VEHICLE,
            camera=CameraSpec(name=CAMERA, width=width, height=height, rate_hz=rate_hz),
            **config,
        )
    )
    try:
        if start:
            sim.start()
        yield sim
    finally:
        sim.stop()
        assert sim.error is None, f"the simulator loop died: {sim.error!r}"
