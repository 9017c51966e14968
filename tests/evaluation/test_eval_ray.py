"""``i2s-flight eval door --executor ray``: the episodes as tasks of a real, local Ray
instance, and the same table as ``--jobs`` gives (deterministic episodes fly the same
wherever they run)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("ray")

CLI = [sys.executable, "-c", "from i2s_flight.app.cli import main; main()"]


def _eval(*args: str) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "I2S_SITL_INSTANCES": "195-199"}
    return subprocess.run(
        [*CLI, "eval", "door", *args], capture_output=True, text=True, timeout=400, env=env
    )


def _episodes(out: Path) -> list[dict]:
    """What the table is made of, per episode (the per-step series are left out: on a
    machine loaded past the frame clock's telemetry wait they may differ in a digit)."""
    rows = json.loads((out / "results.json").read_text())["episodes"]
    keep = ("method", "seed", "success", "outcome", "exit_code", "time_to_cross_s", "subgoals")
    return [{k: e[k] for k in keep} for e in rows]


@pytest.mark.timeout(600)
def test_ray_executor_gives_the_same_table_as_local_jobs(tmp_path: Path) -> None:
    common = ["--seeds", "1000000", "--methods", "cam-axis", "--size", "64", "--no-plots"]
    local = _eval(*common, "--out", str(tmp_path / "local"))
    assert local.returncode == 0, local.stdout + local.stderr
    on_ray = _eval(*common, "--out", str(tmp_path / "ray"), "--executor", "ray")
    assert on_ray.returncode == 0, on_ray.stdout + on_ray.stderr
    assert "on Ray (a local instance)" in on_ray.stdout, on_ray.stdout
    assert "[1/1] cam-axis seed 1000000" in on_ray.stdout
    table = (tmp_path / "local" / "table.md").read_text()
    assert (tmp_path / "ray" / "table.md").read_text() == table
    assert _episodes(tmp_path / "ray") == _episodes(tmp_path / "local")
    # Resuming a Ray folder flies nothing (the records were written by the driver).
    again = _eval(*common, "--out", str(tmp_path / "ray"), "--executor", "ray")
    assert again.returncode == 0 and "1 already done, 0 to fly" in again.stdout


def test_address_without_ray_and_unknown_executors_are_refused(tmp_path: Path) -> None:
    common = ["--seeds", "1000000", "--methods", "cam-axis", "--out", str(tmp_path / "e")]
    r = _eval(*common, "--address", "auto")
    assert r.returncode == 2 and "--address: only with --executor ray" in r.stderr, r.stderr
    r = _eval(*common, "--executor", "slurm")
    assert r.returncode == 2 and "expected local or ray" in r.stderr, r.stderr
