"""``i2s-flight`` exits once its command is done, even with a stray non-daemon thread
left behind (as Zenoh's binding can leave after its session closed): a simulator whose
parent is gone must not linger at interpreter shutdown."""

from __future__ import annotations

import subprocess
import sys
import time

STRAY = (
    "import threading, time; threading.Thread(target=time.sleep, args=(600,)).start(); "
    "from i2s_flight.app.cli import main; main({argv})"
)


def _run(argv: list[str]) -> tuple[int, float, str]:
    t0 = time.monotonic()
    r = subprocess.run(
        [sys.executable, "-c", STRAY.format(argv=argv)], capture_output=True, text=True, timeout=60
    )
    return r.returncode, time.monotonic() - t0, r.stdout + r.stderr


def test_exits_with_the_commands_code_despite_a_stray_thread() -> None:
    code, took_s, out = _run(["--help"])
    assert code == 0 and took_s < 30, (code, took_s)
    assert "mission" in out  # the help was printed (and flushed) before the hard exit
    code, took_s, out = _run(["mission", "/nonexistent/mission.yaml"])
    assert code == 2 and took_s < 30, (code, took_s, out)
