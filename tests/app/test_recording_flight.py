"""The recording of real flights in the embedded SITL (``i2s-flight mission`` as a child
process): a SIGKILL mid-flight leaves a ``flight.rrd`` that Rerun's reader opens up to the
last flush, and ``--view`` serves the live streams to a real browser (headless Chromium,
Debian's ``chromium`` package) that shows the camera stream.

The SITL is kept to MAVLink instances 185-189 through $I2S_SITL_INSTANCES.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

rr = pytest.importorskip("rerun")

from i2s_flight.app.flightlog import read_log  # noqa: E402
from i2s_flight.app.recorder import FLUSH_EVERY_S  # noqa: E402
from i2s_flight.app.recording import RECORDING_NAME  # noqa: E402
from tests.app._chromium import CHROMIUM, Chromium  # noqa: E402
from tests.app.test_recording import read_streams  # noqa: E402

HOLD_MISSION = """\
name: rec_flight
camera: {width: 64, height: 64, fps: 15}
steps:
  - skill: takeoff
    alt_m: 1.0
  - skill: hold
    duration_s: 120
  - skill: land
"""


SERVO_MISSION = HOLD_MISSION.replace(
    "  - skill: hold\n",
    """  - skill: imagine_servo
    prompt: "cross the door"
    eps_phi: 650
    subgoal_budget: 2
    servo_max_steps: 15
    controller: rtvs
    controller_options: {iterations: 2}
    timeout_s: 60
  - skill: hold
""",
).replace("camera:", "foresight: {backend: oracle}\ncamera:")


def _start(
    tmp_path: Path, *extra: str, mission: str = HOLD_MISSION
) -> tuple[subprocess.Popen[str], Path]:
    path = tmp_path / "mission.yaml"
    path.write_text(mission)
    out = tmp_path / "runs"
    env = {
        **os.environ,
        "COLUMNS": "400",
        "I2S_SITL_INSTANCES": "185-189",
        "PYTHONUNBUFFERED": "1",
    }
    cmd = [sys.executable, "-m", "i2s_flight.app.cli", "mission", str(path), "--seed", "1"]
    cmd += ["--no-live", "--no-plots", "--out", str(out), *extra]
    proc = subprocess.Popen(
        cmd,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        env=env,
        cwd=tmp_path,
        start_new_session=True,  # its own group: a kill reaches the SITL child too
    )
    return proc, out


def _wait_hold(out: Path, proc: subprocess.Popen[str], timeout_s: float = 90.0) -> Path:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"the mission exited early ({proc.returncode})")
        for log in out.glob("*/flight.jsonl"):
            try:
                records = read_log(log)
            except ValueError:
                continue
            if any(r.get("kind") == "skill" and r.get("name") == "hold" for r in records):
                return log.parent
        time.sleep(0.1)
    raise AssertionError(f"no hold within {timeout_s} s")


def _stop(proc: subprocess.Popen[str], sig: int) -> str:
    if proc.poll() is None:
        os.killpg(proc.pid, sig)
    try:
        output, _ = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        output, _ = proc.communicate(timeout=10)
    return output


def test_a_kill_9_mid_flight_leaves_a_recording_the_reader_opens(tmp_path: Path) -> None:
    proc, out = _start(tmp_path, mission=SERVO_MISSION)  # a camera mission: it opens one
    try:
        run = _wait_hold(out, proc)
        time.sleep(2.0)  # in the hold: camera frames, telemetry and setpoints streaming
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate(timeout=30)
    finally:
        _stop(proc, signal.SIGKILL)
    assert proc.returncode == -signal.SIGKILL
    # Rerun's reader opens the footerless file (it warns) and reads to its last message.
    with pytest.warns(Warning, match="footer"):
        streams = read_streams(run / RECORDING_NAME)
    log = read_log(run / "flight.jsonl")
    last_log_s = max(r["t_s"] for r in log if isinstance(r.get("t_s"), float))
    assert len(streams["/camera/image"]) >= 5
    telemetry_s = streams["/world/vehicle"]
    assert telemetry_s and streams["/signals/setpoint/sent"]
    # Up to the last flush: what the log had a little before the kill (every FLUSH_EVERY_S
    # of wall time; sim time runs faster than the wall in lockstep, hence the margin).
    assert last_log_s - telemetry_s[-1] < 10 * FLUSH_EVERY_S + 2.0, (last_log_s, telemetry_s[-1])
    log_telemetry = sorted(r["t_s"] for r in log if r["kind"] == "telemetry")
    assert set(np.round(telemetry_s, 6)) <= set(np.round(log_telemetry, 6))  # the log's stamps
    assert not (run / "summary.json").exists()  # it was killed: nothing after the flight


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _read_url(proc: subprocess.Popen[str], timeout_s: float = 60.0) -> tuple[str, list[str]]:
    assert proc.stdout is not None
    lines: list[str] = []
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        m = re.search(r"live view: (http://127\.0\.0\.1:\d+/\S+)", line)
        if m:
            return m.group(1), lines
    raise AssertionError("no 'live view:' address printed:\n" + "".join(lines))


def camera_panel_shows_an_image(png: Path) -> dict[str, float]:
    """Pixel statistics of the camera panel (the blueprint's top left: the left half, the
    top three fifths under the title bar): the share of it that is not the panel's
    background (its most common colour: a camera image is textured, the background flat)
    and how varied it is. The loading page, an empty panel or a spinner fail both."""
    import cv2

    img = cv2.imread(str(png), cv2.IMREAD_COLOR)
    h, w = img.shape[:2]
    panel = img[int(0.1 * h) : int(0.6 * h), int(0.02 * w) : int(0.48 * w)].astype(np.int16)
    colours, counts = np.unique(panel.reshape(-1, 3), axis=0, return_counts=True)
    background = colours[np.argmax(counts)]
    differs = np.abs(panel - background).max(axis=2) > 30
    return {"image_share": float(differs.mean()), "std": float(panel.std())}


@pytest.mark.skipif(
    not CHROMIUM.exists(), reason="/usr/bin/chromium missing: apt-get install chromium"
)
def test_the_live_view_shows_the_camera_stream_in_a_real_browser(tmp_path: Path) -> None:
    web_port = _free_port()
    # Two oracle subgoals, then a hold: the page has a subgoal, a reached view and a path.
    proc, out = _start(tmp_path, "--view", "--view-port", str(web_port), mission=SERVO_MISSION)
    browser = None
    try:
        url, lines = _read_url(proc)
        assert url.startswith(f"http://127.0.0.1:{web_port}/?url=rerun%2Bhttp")
        _wait_hold(out, proc)
        profile = tmp_path / "chromium-profile"
        profile.mkdir()
        browser = Chromium(profile)
        png = tmp_path / "live_view.png"
        png.write_bytes(browser.screenshot(url, wait_s=15.0))
    finally:
        if browser is not None:
            browser.close()
        output = _stop(proc, signal.SIGINT)  # hold, then land
    stats = camera_panel_shows_an_image(png)
    assert stats["image_share"] > 0.2 and stats["std"] > 15, (stats, png)
    assert proc.returncode == 1, output  # an aborted mission, cleanly ended
    if os.environ.get("I2S_KEEP_SCREENSHOT"):
        shutil.copyfile(png, os.environ["I2S_KEEP_SCREENSHOT"])
