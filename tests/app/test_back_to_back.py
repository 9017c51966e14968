"""Five missions back to back on one strict shim, from a cold start (issue 16, done-when).

A real PX4 and a real ArduCopter flew 3 of 14 such missions: the arm came too early on a
cold boot, home moved, every mission ended in LAND where ArduCopter will not arm. Here the
shim (`i2s-flight sitl`, strict: pre-arm phase, moving home, ArduCopter's quiet streams)
and the app are started together, as a user would, and the same take-off / hold / goto /
yaw / forward / land mission is flown five times without restarting the shim.

Both backends fly both dialects (the mavsdk backend on ArduCopter asks for its streams
and sets ArduCopter's modes itself: issue 16 #7). MAVLink instances 167-170. Marked
``flight``: about 3 minutes a case.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.app._flight import api_url
from tests.app.test_cli_errors import i2s_flight

MISSION = """\
name: back_to_back
vehicle: {{connection: '{url}', autopilot: {backend}}}
safety: {{max_speed_xy_m_s: 1.0, max_alt_m: 4.0}}
steps:
  - skill: takeoff
    alt_m: 1.5
  - skill: hold
    duration_s: 1.0
  - skill: goto
    forward_m: 1.0
    right_m: 0.5
  - skill: yaw
    angle_deg: 90
  - skill: forward
    distance_m: 1.0
    speed_m_s: 0.5
  - skill: land
"""


@pytest.mark.flight
@pytest.mark.timeout(900)
@pytest.mark.parametrize(
    ("autopilot", "backend", "instance"),
    [
        ("px4", "mavlink", 167),
        ("px4", "mavsdk", 168),
        ("ardupilot", "mavlink", 169),
        ("ardupilot", "mavsdk", 170),
    ],
)
def test_five_missions_back_to_back_from_a_cold_start(
    tmp_path: Path, autopilot: str, backend: str, instance: int
) -> None:
    path = tmp_path / "m.yaml"
    path.write_text(MISSION.format(url=api_url(instance), backend=backend))
    sitl = subprocess.Popen(
        [sys.executable, "-m", "sitl", "--world", "plain", "--autopilot", autopilot,
         "--instance", str(instance), "--zenoh", "none", "--no-camera", "--speed", "2"],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    codes, took_s = [], []
    try:
        for _ in range(5):  # the first one starts while the shim is still booting
            t0 = time.monotonic()
            code, stderr = i2s_flight("mission", str(path), "--no-live", "--no-plots", cwd=tmp_path)
            codes.append(code)
            took_s.append(round(time.monotonic() - t0, 1))
            assert code == 0, (codes, stderr[-3000:])
    finally:
        sitl.terminate()
        _, sitl_err = sitl.communicate(timeout=30)
    print(f"{autopilot}/{backend}: exit codes {codes}, wall s {took_s}")
    assert codes == [0] * 5
    assert "Traceback" not in sitl_err, sitl_err[-2000:]
