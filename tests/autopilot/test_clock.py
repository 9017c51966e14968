"""The flight's clock is handed to a backend at construction and is part of the Autopilot
protocol: every backend shows the one it was given (the wall by default), and a backend
that cannot wait on a frame clock says so when it is built, before any I/O."""

from __future__ import annotations

import asyncio
import math

import pytest

from i2s_flight.autopilot import Autopilot, open_autopilot
from i2s_flight.frame_clock import DeterministicClock, FrameClock, LockstepClock, WallClock


@pytest.mark.parametrize("backend", ["mavlink", "mavsdk"])
def test_a_backend_runs_its_waits_on_the_clock_it_was_given(backend: str) -> None:
    url = "udpin://0.0.0.0:14540"  # built, never connected
    default = open_autopilot(backend, url)
    assert isinstance(default, Autopilot)
    assert isinstance(default.clock, WallClock) and not default.clock.frame_driven
    paced = LockstepClock()
    ap = open_autopilot(backend, url, clock=paced)
    assert ap.clock is paced and ap.clock.paced


def test_the_mavlink_backend_takes_a_frame_clock_and_mavsdk_refuses_one() -> None:
    frames = FrameClock()
    assert open_autopilot("mavlink", "udpin://0.0.0.0:14540", clock=frames).clock is frames
    with pytest.raises(ValueError, match="mavsdk.*frame clock.*autopilot: mavlink"):
        open_autopilot("mavsdk", "udpin://0.0.0.0:14540", clock=frames)


async def test_a_deterministic_clock_is_the_wall_until_a_runtime_drives_it() -> None:
    """Connecting and waiting for the estimator come before the camera pump moves time."""
    clock = DeterministicClock(FrameClock(stall_s=5.0))
    assert not clock.frame_driven and clock.now_s() == pytest.approx(WallClock().now_s(), abs=1)
    await asyncio.wait_for(clock.tick(0.01), 1.0)  # the wall: no frame needed
    clock.drive()
    assert clock.frame_driven and math.isnan(clock.now_s())
    parked = asyncio.create_task(clock.tick(0.01))
    await asyncio.sleep(0.05)
    assert not parked.done()  # waits for a frame now
    await clock.frames.advance(3.0)
    await asyncio.wait_for(parked, 1.0)
    assert clock.now_s() == 3.0
    clock.release()
    assert not clock.frame_driven and clock.now_s() > 3.0
