"""The flight's clock is handed to a backend at construction and is part of the Autopilot
protocol: every backend shows the one it was given (the wall by default), and a backend
that cannot wait on a frame clock says so when it is built, before any I/O."""

from __future__ import annotations

import pytest

from i2s_flight.autopilot import Autopilot, open_autopilot
from i2s_flight.frame_clock import FrameClock, LockstepClock, WallClock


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
