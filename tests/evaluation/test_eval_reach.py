"""``i2s-flight eval reach`` through the real CLI: real reach episodes (each an
``i2s-flight mission`` process with its own simulated arm agent, on a port range of its
worker's own), the table with the judge's errors, resuming without redoing, a killed
episode recorded as a failure, and the refusals (a folder refusing other settings:
test_reach_units). Agent ports 18300-18399 only."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from evaluation.reach_episodes import reach_record_path, read_reach_record

CLI = [sys.executable, "-c", "from i2s_flight.app.cli import main; main()"]
PORTS = "18300-18399"


def _eval(*args: str, timeout_s: float = 240) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "I2S_AGENT_PORTS": PORTS, "COLUMNS": "300"}  # one line per error
    return subprocess.run(
        [*CLI, "eval", "reach", *args], capture_output=True, text=True, timeout=timeout_s, env=env
    )


def _row(table: str, task: str, method: str) -> list[str]:
    for line in table.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells[:2] == [task, method]:
            return cells
    raise AssertionError(f"no row {task} / {method} in\n{table}")


def _check_real_eval(out: Path, tasks: list[str], seeds: list[int], methods: list[str]) -> None:
    """Every record is there and agrees with its run's summary and the paper's test."""
    used_ranges = set()
    for task in tasks:
        for m in methods:
            for s in seeds:
                rec = read_reach_record(reach_record_path(out, m, task, s))
                assert rec is not None, (m, task, s)
                assert rec.outcome not in ("crashed", "timeout"), rec.error
                assert rec.lin_err_m is not None and rec.rot_err is not None
                assert rec.rot_err_deg is not None and rec.rot_err_deg > 0
                within = rec.lin_err_m < 0.03 and rec.rot_err < 0.03 and not rec.contacts
                assert rec.success == (within and rec.exit_code == 0), rec
                summary = json.loads((Path(rec.run_dir) / "summary.json").read_text())
                assert summary["task"] == task and summary["seed"] == s
                # The agent bound a port of its worker's own range (two halves of PORTS).
                port = int(summary["connection"].rsplit(":", 1)[1])
                lo, hi = map(int, rec.agent_ports.split("-"))
                assert lo <= port <= hi and 18300 <= lo < hi <= 18399
                used_ranges.add(rec.agent_ports)
    assert used_ranges <= {"18300-18349", "18350-18399"}


def test_a_small_real_eval_writes_the_error_table_and_resumes(tmp_path: Path) -> None:
    out = tmp_path / "reach"
    args = [
        "--seeds",
        "1000000",
        "--tasks",
        "red_cube,sorter_round",
        "--methods",
        "oracle,cam-axis",
    ]
    args += ["--size", "64", "--jobs", "2", "--out", str(out)]
    r = _eval(*args)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "0 already done, 4 to run with 2 job(s)" in r.stdout
    _check_real_eval(out, ["red_cube", "sorter_round"], [1000000], ["oracle", "cam-axis"])
    table = (out / "table.md").read_text()
    assert "translation error (cm)" in table and "rotation error (deg)" in table
    for task in ("red_cube", "sorter_round", "**all**"):
        for m in ("oracle", "cam-axis"):
            cells = _row(table, task, m)
            assert re.fullmatch(r"\d/\d \(\d+%\)", cells[2]), cells
            assert re.fullmatch(r"\d+\.\d", cells[6]), cells  # a measured translation error
    # The oracle reaches the red cube (the shipped mission's own method).
    assert _row(table, "red_cube", "oracle")[2] == "1/1 (100%)"
    results = json.loads((out / "results.json").read_text())
    assert results["tasks"] == ["red_cube", "sorter_round"] and len(results["episodes"]) == 4
    assert (out / "plots" / "success_by_task.png").stat().st_size > 1000
    mtimes = {p: p.stat().st_mtime_ns for p in (out / "episodes").rglob("*.json")}
    # Rerunning the same command runs nothing and writes the same table.
    r2 = _eval(*args, "--no-plots")
    assert r2.returncode == 0 and "4 already done, 0 to run" in r2.stdout, r2.stdout
    assert {p: p.stat().st_mtime_ns for p in mtimes} == mtimes
    assert (out / "table.md").read_text() == table


def test_an_episode_that_overruns_is_killed_and_recorded(tmp_path: Path) -> None:
    out = tmp_path / "reach"
    r = _eval(
        "--seeds", "1000001", "--tasks", "charger", "--methods", "oracle",
        "--episode-timeout-s", "2", "--no-plots", "--out", str(out),
    )  # fmt: skip
    assert r.returncode == 0, r.stdout + r.stderr
    rec = read_reach_record(reach_record_path(out, "oracle", "charger", 1000001))
    assert rec is not None and not rec.success and rec.outcome == "timeout"
    assert rec.error.startswith("timeout: no result within 2 s"), rec.error
    cells = _row((out / "table.md").read_text(), "charger", "oracle")
    assert cells[2] == "0/1 (0%)" and cells[5] == "1" and cells[6] == "-"  # crashed, no error


def test_training_seeds_and_arm_less_methods_are_refused(tmp_path: Path) -> None:
    r = _eval("--seeds", "0-3", "--methods", "oracle", "--out", str(tmp_path / "e"))
    assert r.returncode == 2 and "training scenes" in r.stderr, r.stderr
    (tmp_path / "policy").mkdir()
    r = _eval(
        "--seeds", "1000000", "--methods", f"oracle,pose-diffusion:{tmp_path / 'policy'}",
        "--out", str(tmp_path / "e"),
    )  # fmt: skip
    assert r.returncode == 2 and "arm missions do not have" in r.stderr, r.stderr
    r = _eval(
        "--seeds", "1000000", "--tasks", "nope", "--methods", "oracle", "--out", str(tmp_path / "e")
    )
    assert r.returncode == 2 and "unknown task 'nope'" in r.stderr, r.stderr
    assert not (tmp_path / "e").exists()


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_three_methods_two_tasks_two_seeds(tmp_path: Path) -> None:
    out = tmp_path / "reach"
    methods = ["oracle", "rtvs-final", "cam-axis"]
    r = _eval(
        "--seeds", "1000002-1000003", "--tasks", "sorter_round,stack_top",
        "--methods", ",".join(methods), "--jobs", "2", "--out", str(out),
        timeout_s=800,
    )  # fmt: skip
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    _check_real_eval(out, ["sorter_round", "stack_top"], [1000002, 1000003], methods)
    table = (out / "table.md").read_text()
    for m in methods:
        assert re.fullmatch(r"\d/4 \(\d+%\)", _row(table, "**all**", m)[2])
