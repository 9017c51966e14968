"""What a mission needs is checked before anything flies (issue 16 #10, #11).

- A mission without camera skills (take-off, hold, land) flies on a vehicle whose camera
  stream is down: today's app opened the default camera anyway and every setpoint was a hold.
- A camera mission whose camera sends nothing is refused before it arms (it used to arm,
  take off, then fail in the air).
- A privileged foresight (the oracle) with a real vehicle is an invalid mission: exit 2
  before anything is sent (it was refused after connecting, exit 1).

The real shim (``Simulator`` in this process, no camera) and the app as a user runs it.
MAVLink instances 163-165, Zenoh TCP 17840.
"""

from __future__ import annotations

import socket
import threading
from pathlib import Path

import zenoh

from i2s_flight.link.config import ZenohSettings, open_session
from tests.app._flight import api_url, running_sim
from tests.app.test_cli_errors import i2s_flight, one_line

PLAIN_STEPS = """\
  - skill: takeoff
    alt_m: 1.2
  - skill: hold
    duration_s: 1.0
  - skill: land
"""


def _mission(tmp_path: Path, instance: int, steps: str, extra: str = "") -> Path:
    path = tmp_path / "m.yaml"
    path.write_text(
        f"name: needs\nvehicle: {{connection: '{api_url(instance)}', connect_timeout_s: 15}}\n"
        f"{extra}camera: {{width: 64, height: 64, options: {{endpoint: 'tcp/127.0.0.1:17840'}}}}\n"
        f"steps:\n{steps}"
    )
    return path


def test_a_mission_without_camera_skills_flies_with_no_camera_stream(tmp_path: Path) -> None:
    with running_sim(163, world="plain", speed=3.0) as sim:  # no camera, no Zenoh anywhere
        code, stderr = i2s_flight(
            "mission", str(_mission(tmp_path, 163, PLAIN_STEPS)), "--no-live", cwd=tmp_path
        )
        landed = sim.vehicle.state.on_ground and not sim.commander.armed
    assert code == 0, stderr[-2000:]
    assert "camera_stale" not in stderr
    assert landed


def test_a_camera_mission_with_no_frames_is_refused_before_it_arms(tmp_path: Path) -> None:
    steps = PLAIN_STEPS.replace(
        "  - skill: land\n",
        "  - skill: imagine_servo\n    prompt: cross the door\n  - skill: land\n",
    )
    router: zenoh.Session = open_session(ZenohSettings.server("tcp/127.0.0.1:17840"))
    try:
        with running_sim(164, world="plain", speed=3.0) as sim:  # Zenoh up, no camera on it
            armed_ever = [False]
            done = threading.Event()

            def watch() -> None:  # the vehicle's own state, all through the mission
                while not done.wait(0.01):
                    armed_ever[0] |= sim.commander.armed

            watcher = threading.Thread(target=watch, daemon=True)
            watcher.start()
            try:
                code, stderr = i2s_flight(
                    "mission",
                    str(_mission(tmp_path, 164, steps, "foresight: {backend: warp}\n")),
                    "--no-live",
                    cwd=tmp_path,
                )
            finally:
                done.set()
                watcher.join()
            on_ground = sim.vehicle.state.on_ground
    finally:
        router.close()
    assert code == 1, stderr[-2000:]
    assert "no frame within" in stderr and "not arming" in stderr, stderr[-2000:]
    assert on_ground and not armed_ever[0]


def test_a_privileged_foresight_with_a_real_vehicle_is_invalid_before_sending(
    tmp_path: Path,
) -> None:
    vehicle = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    vehicle.bind(("127.0.0.1", 14540 + 165))
    vehicle.settimeout(0.5)
    try:
        path = _mission(tmp_path, 165, PLAIN_STEPS, "foresight: {backend: oracle}\n")
        code, stderr = i2s_flight(
            "mission",
            str(path),
            "--connect",
            f"udpout://127.0.0.1:{14540 + 165}",
            "--no-live",
            cwd=tmp_path,
        )
        try:
            got = vehicle.recv(1024)
        except TimeoutError:
            got = b""
    finally:
        vehicle.close()
    assert code == 2, stderr
    line = one_line(stderr)
    assert "foresight.backend: 'oracle' is privileged" in line and "real vehicle" in line, line
    assert got == b""  # not one byte reached the vehicle
    assert not (tmp_path / "runs").exists()


def test_a_cold_ardupilot_is_waited_for_with_progress_past_the_connect_timeout(
    tmp_path: Path,
) -> None:
    """Issue 16 #5: a cold ArduCopter sends its first LOCAL_POSITION_NED about 41 s after
    boot; the 30 s connect timeout ran out first. The readiness wait has its own timeout
    (``vehicle.ready_timeout_s``, 90 s) and says what it is waiting for."""
    from sitl.sim import SimConfig, Simulator

    cfg = SimConfig(
        world="plain",
        autopilot="ardupilot",
        instance=166,
        speed=2.5,
        prearm_s=32.0,
        camera=None,
        zenoh_endpoint=None,
    )
    path = tmp_path / "m.yaml"
    path.write_text(
        f"name: cold\nvehicle: {{connection: '{api_url(166)}', connect_timeout_s: 3}}\n"
        f"steps:\n{PLAIN_STEPS}"
    )
    with Simulator(cfg) as sim:
        code, stderr = i2s_flight("mission", str(path), "--no-live", cwd=tmp_path)
        assert sim.error is None
    assert code == 0, stderr[-2000:]
    said = [line for line in stderr.splitlines() if "autopilot not ready after" in line]
    assert said and "(waiting up to 90 s): no LOCAL_POSITION_NED" in said[0], stderr[-3000:]
