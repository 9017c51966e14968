"""Arrival on a vehicle whose estimate drifts (issue 16 #3).

Real PX4's estimate was up to 1.2 m from the truth and SIH drifted 0.3-1.4 m in a 3 s hold;
goto's 0.15 m and a P loop that slows to nothing near the target timed out 0.35-1.0 m short.
The strict shim's estimator (sitl/estimator.py) pulls the reported position about as a real
EKF does; with seed 196 its error is 0.3-1.0 m (mean 0.8 m) for most of the flight, a hard
case. The gotos and the forward flight must arrive, the take-off must end only once the
autopilot's own climb is over (its EXTENDED_SYS_STATE has left TAKEOFF), and the landing
waits for its land detector.

The real shim (``Simulator`` in this process, plain world, no camera) and the app as a user
runs it. MAVLink instance 170.
"""

from __future__ import annotations

import math
import threading
from pathlib import Path

from tests.app._flight import api_url, running_sim
from tests.app.test_cli_errors import i2s_flight

STEPS = """\
  - skill: takeoff
    alt_m: 1.5
  - skill: goto
    north_m: 1.0
    timeout_s: 12
  - skill: goto
    east_m: 1.0
    timeout_s: 12
  - skill: goto
    north_m: -1.0
    east_m: -1.0
    timeout_s: 15
  - skill: forward
    distance_m: 1.0
    speed_m_s: 0.5
    timeout_s: 12
  - skill: hold
    duration_s: 1.0
  - skill: land
"""


def test_gotos_arrive_on_a_vehicle_whose_estimate_drifts(tmp_path: Path) -> None:
    path = tmp_path / "m.yaml"
    path.write_text(
        f"name: arrival\nvehicle: {{connection: '{api_url(170)}', connect_timeout_s: 15}}\n"
        f"steps:\n{STEPS}"
    )
    with running_sim(170, world="plain", speed=3.0, seed=196) as sim:
        off_m, done = [0.0], threading.Event()

        def watch() -> None:  # how far the estimate is from the truth, all flight
            while not done.wait(0.05):
                off_m[0] = max(off_m[0], math.hypot(*sim.estimator.e_m[:2]))

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        try:
            code, stderr = i2s_flight("mission", str(path), "--no-live", cwd=tmp_path)
        finally:
            done.set()
            watcher.join()
        modes = [(c.mode.name, c.reason) for c in sim.commander.mode_log]
        landed = sim.vehicle.state.on_ground and not sim.commander.armed
    assert code == 0, stderr[-3000:]
    assert "timeout" not in stderr
    assert landed
    assert off_m[0] > 0.5, off_m  # the estimate really was off the truth
    # The take-off returned after PX4's own "takeoff complete", not on the way up.
    names = [m for m, _ in modes]
    assert names.index("OFFBOARD") > names.index("HOLD"), modes
    assert ("HOLD", "takeoff complete") in modes[: names.index("OFFBOARD")], modes


def test_take_off_is_done_when_the_autopilots_climb_is_over_near_the_target() -> None:
    import numpy as np

    from i2s_flight.autopilot.base import (
        LANDED_IN_AIR,
        LANDED_ON_GROUND,
        LANDED_TAKEOFF,
        LANDED_UNKNOWN,
        Telemetry,
        at_takeoff_height,
    )

    def t(height_m: float, landed: int, vz: float = 0.0) -> Telemetry:
        return Telemetry(
            p_ned_m=np.array([0.0, 0.0, -height_m]),
            v_ned_m_s=np.array([0.0, 0.0, vz]),
            landed_state=landed,
        )

    assert at_takeoff_height(t(1.5, LANDED_IN_AIR), 1.5)
    assert not at_takeoff_height(t(1.5, LANDED_TAKEOFF), 1.5)  # still its own climb
    assert not at_takeoff_height(t(1.5, LANDED_ON_GROUND), 1.5)
    assert not at_takeoff_height(t(1.5, LANDED_IN_AIR, vz=-0.5), 1.5)  # still climbing
    # A real estimate's altitude wanders: 0.35 m off the target is there (0.2 m was not).
    assert at_takeoff_height(t(1.15, LANDED_IN_AIR), 1.5)
    assert at_takeoff_height(t(1.85, LANDED_UNKNOWN), 1.5)  # no EXTENDED_SYS_STATE: height
    assert not at_takeoff_height(t(0.9, LANDED_IN_AIR), 1.5)
