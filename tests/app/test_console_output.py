"""What ``i2s-flight mission`` writes to the console (issue 18, case 5): log records print
above the live table instead of through it, and MAVSDK's own log (colour codes even into
a file, another clock) goes through ours at DEBUG or not at all.

On a terminal the output is replayed on a screen grid (``tests/app/_terminal.py``): a
live display's damage is in what its cursor moves leave, not in the bytes. Embedded SITL
instances 163-165 ($I2S_SITL_INSTANCES; a caller's own range wins, for parallel runs).
"""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tests.app._terminal import run_in_pty, screen

TITLE = "i2s-flight mission"  # the live table's title
# Our log lines: "2026-12-21 02:53:18,044 INFO i2s_flight.app.runtime: offboard started"
OUR_LOG_LINE = re.compile(r"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d,\d{3} [A-Z]+ [\w.]+: ")
# MAVSDK's own: "[02:53:31|Info ] MAVSDK version: v4.1.0 (mavsdk_impl.cpp:58)"
MAVSDK_LINE = re.compile(r"\[\d\d:\d\d:\d\d\|\w+ *\]")
ANSI = "\x1b"
BOX = "┌┐└┘├┤│─┬┴┼"

STEPS = """\
  - skill: takeoff
    alt_m: 1.0
  - skill: hold
    duration_s: 2
  - skill: land
"""


def _mission(path: Path, vehicle: str = "") -> Path:
    path.write_text(
        f"name: console_test\n{vehicle}camera: {{width: 64, height: 64, fps: 15}}\nsteps:\n{STEPS}"
    )
    return path


def _env() -> dict[str, str]:
    return {
        **os.environ,
        "I2S_SITL_INSTANCES": os.environ.get("I2S_SITL_INSTANCES", "163-165"),
        "PYTHONUNBUFFERED": "1",
    }


def _torn_table_lines(lines: list[str]) -> list[str]:
    """Lines that hold part of a table and something else (a log record written into it)."""
    return [
        line
        for line in lines
        if any(c in BOX for c in line) and not (line[0] in BOX and line[-1] in BOX)
    ]


def test_log_records_print_above_the_live_table_on_a_terminal() -> None:
    """The CLI's logging (its root callback's set-up) and the mission's live display on
    the app's console, with records logged while the display runs (a second, no flight;
    the slow flight below is the whole command)."""
    script = (
        "import logging, time\n"
        "from i2s_flight.app.cli import _root\n"
        "from i2s_flight.app.console import stderr_console\n"
        "from i2s_flight.app.flier import LiveDisplay, Progress\n"
        "_root(verbose=False)\n"
        "progress = Progress(stderr_console(), enabled=True)\n"
        "with LiveDisplay(progress):\n"
        "    for i in range(4):\n"
        "        progress(t_s=float(i), skill='hold', status='start')\n"
        "        logging.getLogger('i2s_flight.test').info('record %d during the display', i)\n"
        "        time.sleep(0.3)\n"
    )
    code, out = run_in_pty([sys.executable, "-c", script], _env(), timeout_s=60)
    assert code == 0, out
    lines = [line for line in screen(out) if line]
    assert sum(TITLE in line for line in lines) == 1, "\n".join(lines)
    assert not _torn_table_lines(lines), "\n".join(lines)
    records = [line for line in lines if "during the display" in line]
    assert len(records) == 4 and all(OUR_LOG_LINE.match(r) for r in records), "\n".join(lines)
    # all above the table, which ends the output
    assert lines.index(records[-1]) < next(i for i, line in enumerate(lines) if TITLE in line)
    assert lines[-1].startswith("└")


def _udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.mark.parametrize("verbose", [False, True], ids=["quiet", "verbose"])
def test_mavsdk_log_is_ours_at_debug_without_colour_codes(tmp_path: Path, verbose: bool) -> None:
    """Not on a terminal (a pipe, as in CI or a log file): MAVSDK says its version as it
    starts, then nothing answers on ``udpin`` and the connection times out."""
    path = _mission(tmp_path / "m.yaml", "vehicle: {connect_timeout_s: 1}\n")
    cmd = [sys.executable, "-m", "i2s_flight.app.cli", *(["-v"] if verbose else []), "mission"]
    cmd += [str(path), "--connect", f"udpin://127.0.0.1:{_udp_port()}", "--autopilot", "mavsdk"]
    cmd += ["--no-plots", "--out", str(tmp_path / "runs")]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=_env(), cwd=tmp_path, timeout=60)
    output = proc.stdout + proc.stderr
    assert proc.returncode == 1 and "no autopilot HEARTBEAT" in output, output
    assert ANSI not in output, output
    assert not MAVSDK_LINE.search(output), output
    version = [line for line in output.splitlines() if "MAVSDK version" in line]
    if verbose:  # through our logger, our format, at DEBUG, said to be MAVSDK's
        assert len(version) == 1 and OUR_LOG_LINE.match(version[0]), output
        assert " DEBUG i2s_flight.autopilot.mavsdk.lib: MAVSDK info: " in version[0]
    else:
        assert not version, output


@pytest.mark.slow
@pytest.mark.timeout(300)
@pytest.mark.parametrize("terminal", [True, False], ids=["terminal", "pipe"])
def test_a_mavsdk_flights_console_is_ours_alone(tmp_path: Path, terminal: bool) -> None:
    """Take off, hold, land through MAVSDK in the embedded SITL. The runtime logs "offboard
    started" and "offboard stopped" while the live table runs; MAVSDK logs as it connects
    and as PX4 reports arming, take-off and landing."""
    path = _mission(tmp_path / "m.yaml")
    cmd = [sys.executable, "-m", "i2s_flight.app.cli", "mission", str(path), "--world", "plain"]
    cmd += ["--seed", "1", "--autopilot", "mavsdk", "--no-plots", "--out", str(tmp_path / "runs")]
    if terminal:
        code, out = run_in_pty(cmd, _env(), cwd=str(tmp_path), timeout_s=240)
        lines = [line for line in screen(out) if line]
    else:
        proc = subprocess.run(
            cmd, capture_output=True, text=True, env=_env(), cwd=tmp_path, timeout=240
        )
        code, out = proc.returncode, proc.stdout + proc.stderr
        lines = out.splitlines()
        assert ANSI not in out, out  # plain lines in a file: no colours, no cursor moves
    text = "\n".join(lines)
    assert code == 0, text
    assert not [line for line in lines if MAVSDK_LINE.search(line)], text
    for message in ("offboard started", "offboard stopped"):
        (line,) = [line for line in lines if line.endswith(message)]
        assert OUR_LOG_LINE.match(line), text
    if terminal:
        assert sum(TITLE in line for line in lines) == 1, text
        assert not _torn_table_lines(lines), text
