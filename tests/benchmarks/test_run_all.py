"""benchmarks/run_all.py for real: a cheap benchmark in its own process, its metrics in the
one table and the JSON; a benchmark that crashes or hangs gets a failed row."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from rich.console import Console

from benchmarks.run_all import BENCHMARKS, Bench, run_one

ROOT = Path(__file__).resolve().parents[2]


def _run_all(*args: str, timeout_s: float = 120.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(ROOT / "benchmarks" / "run_all.py"), *args],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        cwd=ROOT,
    )


def test_quick_servo_step_prints_one_table_and_writes_same_run_ratios(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    proc = _run_all("--quick", "--only", "servo_step", "--json", str(out))
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    text = proc.stdout
    assert "[1/1] servo_step" in text and "servo_step: ok" in text
    assert "bare DIS-MEDIUM, 128 px" in text and "rtvs step, 128 px" in text
    assert "CPUs; load average" in text and "at end" in text
    doc = json.loads(out.read_text())
    assert doc["quick"] is True and doc["failed"] == []
    assert doc["machine"]["cpus"] == os.cpu_count() and len(doc["machine"]["load_end"]) == 3
    (bench,) = doc["benchmarks"]
    assert bench["name"] == "servo_step" and bench["status"] == "ok"
    by = {m["name"]: m for m in bench["metrics"]}
    bare = by["bare DIS-MEDIUM, 128 px"]["value"]
    step = by["rtvs step, 128 px"]
    assert bare > 0 and step["ref"] == "bare DIS-MEDIUM, 128 px"
    assert step["ratio"] == pytest.approx(step["value"] / bare)
    # RTVS runs two DIS flows and an optimisation on top: it cannot cost less than one flow.
    assert step["ratio"] > 1.0


def test_unknown_benchmark_is_refused_by_name() -> None:
    proc = _run_all("--only", "servo_step,warp_drive", timeout_s=60)
    assert proc.returncode == 2 and "warp_drive" in proc.stderr and "sitl_rtf" in proc.stderr


def _bench(tmp_path: Path, body: str) -> Bench:
    script = tmp_path / "bench.py"
    script.write_text(body)
    return Bench(script, "a test benchmark", (), timeout_s=30.0)


def test_a_crashing_benchmark_gets_its_error_in_the_row(tmp_path: Path) -> None:
    bench = _bench(tmp_path, "raise RuntimeError('the flow library is missing')\n")
    r = run_one("crash", bench, (), 30.0, tmp_path, dict(os.environ), Console(file=io.StringIO()))
    assert r.status == "failed" and r.error.startswith("exit 1:")
    assert "RuntimeError: the flow library is missing" in r.error


def test_a_benchmark_that_writes_no_metrics_fails(tmp_path: Path) -> None:
    bench = _bench(tmp_path, "print('a table, but no --json')\n")
    r = run_one("mute", bench, (), 30.0, tmp_path, dict(os.environ), Console(file=io.StringIO()))
    assert r.status == "failed" and "no --json output" in r.error


def test_a_hanging_benchmark_is_stopped_at_its_timeout(tmp_path: Path) -> None:
    pid_file = tmp_path / "pid"
    bench = _bench(
        tmp_path,
        "import os, time, pathlib\n"
        f"pathlib.Path({str(pid_file)!r}).write_text(str(os.getpid()))\n"
        "time.sleep(120)\n",
    )
    console = Console(file=io.StringIO(), width=200)
    t0 = time.monotonic()
    r = run_one("hang", bench, (), 1.0, tmp_path, dict(os.environ), console, tick_s=0.25)
    assert r.status == "failed" and r.error == "timed out after 1 s"
    assert time.monotonic() - t0 < 20.0
    pid = int(pid_file.read_text())
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # gone (waited for, so not even a zombie)
    assert "hang: " in console.file.getvalue()  # type: ignore[attr-defined]  # progress line


def test_every_benchmark_script_exists_and_takes_json() -> None:
    for name, b in BENCHMARKS.items():
        assert b.script.is_file(), name
        assert "add_json_option" in b.script.read_text(), name
