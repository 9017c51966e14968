"""``i2s-flight sitl`` run as a user runs it, when its ports are taken: one line saying
which port is busy and what to pass instead, exit 2, no traceback; the instance it
suggests starts. MAVLink instances 250-252 (UDP 14790-14792, 14830-14832, 14800-14802,
18820-18822) and Zenoh TCP 18450 belong to this file."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

SITL = [str(Path(sys.executable).with_name("i2s-flight")), "sitl", "--no-camera"]


def _error_line(stderr: str) -> str:
    assert "Traceback" not in stderr, stderr
    lines = [ln for ln in stderr.splitlines() if ln.strip() and "pybullet build time" not in ln]
    assert len(lines) == 1, stderr
    return lines[0]


def _run(*args: str) -> tuple[int, str]:
    proc = subprocess.run(
        [*SITL, *args],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "COLUMNS": "80"},
    )
    return proc.returncode, proc.stderr


def test_a_busy_mavlink_port_names_it_and_a_free_instance_which_then_starts() -> None:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("127.0.0.1", 14580 + 250))  # instance 250's API port
        code, stderr = _run("--instance", "250", "--zenoh", "none")
    assert code == 2, stderr
    assert _error_line(stderr) == (
        "sitl: MAVLink api link: cannot bind UDP 127.0.0.1:14830: Address already in use; "
        "instance 250 is taken (another SITL or PX4 SITL running?): pick another with "
        "--instance N (it offsets every MAVLink port), e.g. --instance 251"
    )
    # The suggestion is one that works.
    proc = subprocess.Popen(
        [*SITL, "--instance", "251", "--zenoh", "none"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stdout is not None
        deadline = time.monotonic() + 60
        line = ""
        while time.monotonic() < deadline and "SITL READY" not in line:
            line = proc.stdout.readline()
            if not line and proc.poll() is not None:
                break
        assert line.startswith("SITL READY instance=251"), proc.stderr and proc.stderr.read()
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=30) == 0
        # Issue 18, case 5: not on a terminal (a pipe, a log file, CI) the banner's lines
        # are not wrapped at 80 columns, so its commands copy and paste whole.
        assert proc.stderr is not None
        banner = proc.stderr.read()
        gcs = next(ln for ln in banner.splitlines() if "MAVLink GCS" in ln)
        assert gcs.rstrip().endswith("--master=udpin:0.0.0.0:14801)"), banner
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_busy_zenoh_endpoint_names_it_and_the_options() -> None:
    with socket.socket() as taken:
        taken.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        taken.bind(("127.0.0.1", 18450))
        taken.listen()
        code, stderr = _run("--instance", "252", "--zenoh", "tcp/127.0.0.1:18450")
    assert code == 2, stderr
    assert _error_line(stderr) == (
        "sitl: Zenoh endpoint tcp/127.0.0.1:18450: Address already in use (another SITL "
        "running?); pick another with --zenoh tcp/127.0.0.1:PORT, or --zenoh none for "
        "MAVLink only"
    )
