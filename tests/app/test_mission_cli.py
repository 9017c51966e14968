"""``i2s-flight mission`` end to end: malformed files are refused before anything is sent,
and SIGINT during a flight in the embedded SITL holds, then lands, and exits cleanly.

The CLI runs for real: typer's CliRunner on ``i2s_flight.app.cli.app`` in this process, or
``python -m i2s_flight.app.cli`` as a child process. MAVLink instances 170-179 (UDP 14710-14719
for the vehicle URLs; the embedded SITL is kept to 175-179 through $I2S_SITL_INSTANCES).
"""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from i2s_flight.app.cli import app
from i2s_flight.app.flightlog import read_log
from i2s_flight.udp_ports import px4_sitl_ports, udp_ports_free
from tests.app._flight import is_zero

VEHICLE_PORT = 14540 + 170  # where `--connect udpout://127.0.0.1:PORT` would send
WIDE = {"COLUMNS": "400"}  # rich wraps long lines at the terminal width otherwise

TAKEOFF = """\
  - skill: takeoff
    alt_m: 1.0
"""
CASES: dict[str, tuple[str, int, str]] = {
    # name: (steps, line of the error, what the message must say after "file:line: ")
    "unknown_skill": (
        TAKEOFF + "  - skill: fly_to_moon\n  - skill: land\n",
        7,
        "steps[1]: unknown skill 'fly_to_moon'",
    ),
    "wrong_type": (
        "  - skill: takeoff\n    alt_m: high\n  - skill: land\n",
        6,
        "steps[0].takeoff.alt_m: expected a number, got 'high'",
    ),
    "negative_speed": (
        TAKEOFF + "  - skill: forward\n    distance_m: 2.0\n    speed_m_s: -0.5\n  - skill: land\n",
        9,
        "steps[1].forward.speed_m_s: must be > 0, got -0.5",
    ),
    "missing_prompt": (
        TAKEOFF + "  - skill: imagine_servo\n    eps_phi: 650\n  - skill: land\n",
        7,
        "steps[1].imagine_servo.prompt: required field is missing",
    ),
    "yaml_syntax": (
        "  - skill: takeoff\n    alt_m: [1.0\n  - skill: land\n",
        7,
        "YAML syntax error",
    ),
}


def _mission(
    steps: str, *, connection: str | None = None, foresight: str = "foresight: {backend: oracle}"
) -> str:
    vehicle = (
        f"vehicle: {{connection: '{connection}', connect_timeout_s: 1}}\n" if connection else ""
    )
    return (
        f"name: cli_test\n{vehicle}{foresight}\ncamera: {{width: 64, height: 64}}\nsteps:\n{steps}"
    )


@pytest.fixture
def vehicle_port() -> Iterator[socket.socket]:
    """A UDP socket where the vehicle URL points: a sent packet would land here."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", VEHICLE_PORT))
    s.settimeout(0.3)
    try:
        yield s
    finally:
        s.close()


def _received(sock: socket.socket) -> list[bytes]:
    got = []
    while True:
        try:
            got.append(sock.recv(4096))
        except TimeoutError:
            return got


def _children() -> list[str]:
    """Command lines of this process's living children (an embedded SITL would be one)."""
    me, out = os.getpid(), []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
            if int(fields[1]) == me and fields[0] != "Z":
                out.append((stat.parent / "cmdline").read_text().replace("\0", " "))
        except (OSError, IndexError, ValueError):
            continue
    return out


def _one_line(text: str) -> str:
    return re.sub(r"\s+", " ", text)


@pytest.mark.parametrize("via", ["connect", "embedded_sitl"])
@pytest.mark.parametrize("case", list(CASES))
def test_malformed_mission_exits_2_naming_file_line_and_field_before_sending(
    tmp_path: Path, vehicle_port: socket.socket, case: str, via: str
) -> None:
    steps, line, message = CASES[case]
    path = tmp_path / f"{case}.yaml"
    path.write_text(_mission(steps))
    out = tmp_path / "runs"
    args = ["mission", str(path), "--out", str(out), "--no-live", "--no-plots"]
    if via == "connect":
        args += ["--connect", f"udpout://127.0.0.1:{VEHICLE_PORT}"]
    result = CliRunner().invoke(app, args, env=WIDE)
    text = _one_line(result.output)
    assert result.exit_code == 2, text
    assert f"{path}:{line}: {message}" in text, text
    # Refused before anything happened: no packet, no run folder, no simulator.
    assert _received(vehicle_port) == []
    assert not out.exists()
    assert "embedded SITL" not in text and _children() == []


def test_a_valid_mission_does_reach_the_vehicle_port(
    tmp_path: Path, vehicle_port: socket.socket
) -> None:
    """The control for the test above: the same CLI with a good file sends at once."""
    path = tmp_path / "good.yaml"
    path.write_text(
        _mission(
            TAKEOFF + "  - skill: land\n",
            connection=f"udpout://127.0.0.1:{VEHICLE_PORT}",
            foresight="",  # the oracle is refused for a real vehicle (test_mission_needs.py)
        )
    )
    result = CliRunner().invoke(
        app,
        ["mission", str(path), "--out", str(tmp_path / "runs"), "--no-live", "--no-plots"],
        env=WIDE,
    )
    assert result.exit_code == 1, (
        result.output
    )  # nobody answers: ConnectionTimeout, a failed flight
    packets = _received(vehicle_port)
    assert packets and packets[0][0] == 0xFD  # a MAVLink 2 frame: our HEARTBEAT
    (run,) = list((tmp_path / "runs").iterdir())
    assert "no autopilot HEARTBEAT" in json.loads((run / "summary.json").read_text())["failure"]


@pytest.mark.parametrize(
    ("foresight", "line", "message"),
    [
        (
            "foresight:\n  backend: oracle\n  options: {timeout_s: -1}",
            4,
            "foresight.options.timeout_s: expected seconds > 0, got -1",
        ),
        ("foresight: {backend: no_such_model}", None, "foresight.backend: unknown 'no_such_model'"),
    ],
)
def test_bad_backend_settings_exit_2_before_sending(
    tmp_path: Path, vehicle_port: socket.socket, foresight: str, line: int | None, message: str
) -> None:
    path = tmp_path / "m.yaml"
    path.write_text(_mission(TAKEOFF + "  - skill: land\n", foresight=foresight))
    args = [
        "mission",
        str(path),
        "--connect",
        f"udpout://127.0.0.1:{VEHICLE_PORT}",
        "--out",
        str(tmp_path / "runs"),
    ]
    result = CliRunner().invoke(app, args, env=WIDE)
    text = _one_line(result.output)
    assert result.exit_code == 2, text
    assert (f"{path}:{line}: {message}" if line else message) in text, text
    assert _received(vehicle_port) == [] and not (tmp_path / "runs").exists()


def test_the_console_entry_point_exits_2(tmp_path: Path, vehicle_port: socket.socket) -> None:
    steps, line, message = CASES["negative_speed"]
    path = tmp_path / "bad.yaml"
    path.write_text(_mission(steps))
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "i2s_flight.app.cli",
            "mission",
            str(path),
            "--connect",
            f"udpout://127.0.0.1:{VEHICLE_PORT}",
        ],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, **WIDE},
        cwd=tmp_path,
    )
    assert proc.returncode == 2, proc.stderr
    assert f"{path}:{line}: {message}" in _one_line(proc.stderr)
    assert "Traceback" not in proc.stderr
    assert _received(vehicle_port) == [] and not (tmp_path / "runs").exists()


# --- SIGINT ---------------------------------------------------------------------------


def _udp_ports_free(instance: int) -> bool:
    return udp_ports_free(px4_sitl_ports(instance))


def _wait_for_log(out: Path, predicate: Any, timeout_s: float, proc: subprocess.Popen[str]) -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            output = proc.stdout.read() if proc.stdout else ""
            raise AssertionError(f"the mission exited early ({proc.returncode}):\n{output[-4000:]}")
        for log in out.glob("*/flight.jsonl"):
            try:
                if any(predicate(r) for r in read_log(log)):
                    return
            except ValueError:
                pass  # a line being written
        time.sleep(0.1)
    raise AssertionError(f"nothing in the flight log matched within {timeout_s} s")


def test_sigint_during_a_flight_holds_then_lands_and_exits_cleanly(tmp_path: Path) -> None:
    path = tmp_path / "long_hold.yaml"
    path.write_text(
        "name: sigint_test\ncamera: {width: 64, height: 64, fps: 15}\nsteps:\n"
        + TAKEOFF
        + "  - skill: hold\n    duration_s: 300\n  - skill: land\n"
    )
    out = tmp_path / "runs"
    env = {
        **os.environ,
        **WIDE,
        "I2S_SITL_INSTANCES": "175-179",
        "PYTHONUNBUFFERED": "1",
        "PYTHONFAULTHANDLER": "1",
    }
    cmd = [
        sys.executable,
        "-m",
        "i2s_flight.app.cli",
        "mission",
        str(path),
        "--seed",
        "1",
        "--no-live",
        "--no-plots",
        "--out",
        str(out),
    ]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=tmp_path
    )
    try:
        _wait_for_log(
            out,
            lambda r: (
                r.get("kind") == "skill" and r.get("name") == "hold" and r.get("status") == "start"
            ),
            90.0,
            proc,
        )
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        try:
            output, _ = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.send_signal(signal.SIGABRT)  # faulthandler: every thread's stack
            stuck, _ = proc.communicate(timeout=10)
            raise AssertionError(f"still running 60 s after SIGINT:\n{stuck[-8000:]}") from None
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    assert proc.returncode == 1, output  # an aborted mission is a failed one, cleanly ended
    assert "Traceback" not in output, output
    (run,) = list(out.iterdir())
    summary = json.loads((run / "summary.json").read_text())
    report = summary["report"]
    assert report["safe_end"] == "held, then landed", summary
    assert "SIGINT" in report["failure"]
    assert [(s["skill"], s["ok"]) for s in report["steps"]] == [("takeoff", True), ("hold", False)]
    # The log: abort -> hold requested (and sent) for a while -> offboard left -> landed.
    records = read_log(run / "flight.jsonl")
    i_abort = next(
        i
        for i, r in enumerate(records)
        if r["kind"] == "event" and r["message"].startswith("abort: SIGINT")
    )
    i_off = next(
        i
        for i, r in enumerate(records)
        if r["kind"] == "event" and r["message"] == "offboard stopped"
    )
    held = [r for r in records[i_abort:i_off] if r["kind"] == "setpoint"]
    assert held and all(is_zero(r["requested"]) and is_zero(r["sent"]) for r in held)
    # Held for 1 s first: the log runs on the autopilot's clock, and the lockstep SITL's
    # sim time runs faster than the wall here, so that is few setpoints.
    assert records[i_off]["t_s"] - records[i_abort]["t_s"] >= 1.0
    assert not [r for r in records[i_off:] if r["kind"] == "setpoint"]
    telemetry = [r for r in records[i_off:] if r["kind"] == "telemetry"]
    assert telemetry and not telemetry[-1]["in_air"] and abs(telemetry[-1]["p_ned_m"][2]) < 0.1
    # The simulator saw it land where it hovered, and its process is gone.
    sitl = summary["sitl"]
    assert abs(sitl["p_ned_m"][2] - sitl["world"]["spawn_p_ned_m"][2]) < 0.1, sitl["p_ned_m"]
    instance = int(summary["connection"].rsplit(":", 1)[1]) - 14540
    assert 175 <= instance <= 179
    assert _udp_ports_free(instance)
