"""``i2s-flight eval door`` through the real CLI: finished episodes are kept on a rerun,
a failing episode is a recorded failure with its error, and a folder refuses other
settings. (Real flights of every method: tests/evaluation/test_eval_flights.py, slow.)"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from evaluation.episodes import EpisodeRecord, read_record, record_path, write_record

CLI = [sys.executable, "-c", "from i2s_flight.app.cli import main; main()"]


def _eval(*args: str, env_extra: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "I2S_SITL_INSTANCES": "190-194", **(env_extra or {})}
    return subprocess.run(
        [*CLI, "eval", "door", *args], capture_output=True, text=True, timeout=240, env=env
    )


def test_resume_keeps_finished_episodes_and_records_failures(tmp_path: Path) -> None:
    out = tmp_path / "eval"
    broken = tmp_path / "not_a_model"
    broken.mkdir()
    methods = f"oracle,ip2p:{broken}"
    # A finished oracle episode from an earlier (interrupted) run of the same command.
    done = EpisodeRecord("oracle", 1000000, True, "crossed", 0, time_to_cross_s=50.0, subgoals=5)
    write_record(out, done)
    mtime = record_path(out, "oracle", 1000000).stat().st_mtime_ns
    args = ["--seeds", "1000000", "--methods", methods, "--size", "64", "--out", str(out)]
    r = _eval(*args, "--no-plots")
    assert r.returncode == 0, r.stdout + r.stderr
    assert "1 already done, 1 to fly" in r.stdout
    # The oracle episode was not flown again.
    assert record_path(out, "oracle", 1000000).stat().st_mtime_ns == mtime
    # The broken model's episode is a failure that carries its error.
    rec = read_record(record_path(out, "ip2p-not_a_model", 1000000))
    assert rec is not None and not rec.success and rec.outcome == "failed"
    assert "i2s_model.json" in rec.error, rec.error
    table = (out / "table.md").read_text()
    assert "| oracle | 1/1 (100%) |" in table and "| 0/1 (0%) |" in table
    results = json.loads((out / "results.json").read_text())
    assert {e["method"] for e in results["episodes"]} == {"oracle", "ip2p-not_a_model"}
    # Rerunning the same command flies nothing and writes the same table.
    r2 = _eval(*args, "--no-plots")
    assert r2.returncode == 0 and "2 already done, 0 to fly" in r2.stdout
    assert (out / "table.md").read_text() == table
    # Other settings on the same folder are refused, naming what differs.
    r3 = _eval("--seeds", "1000000", "--methods", methods, "--size", "96", "--out", str(out))
    assert r3.returncode == 2 and "size" in r3.stderr, r3.stderr


def test_training_seeds_need_consent(tmp_path: Path) -> None:
    r = _eval("--seeds", "0-3", "--methods", "oracle", "--out", str(tmp_path / "e"))
    assert r.returncode == 2
    assert "training rooms" in r.stderr
    assert not (tmp_path / "e").exists()


def test_an_episode_that_overruns_is_killed_and_recorded(tmp_path: Path) -> None:
    out = tmp_path / "eval"
    args = ["--seeds", "1000001", "--methods", "oracle", "--size", "64", "--out", str(out)]
    r = _eval(*args, "--episode-timeout-s", "3", "--no-plots")
    assert r.returncode == 0, r.stdout + r.stderr
    rec = read_record(record_path(out, "oracle", 1000001))
    assert rec is not None and not rec.success and rec.outcome == "timeout"
    assert rec.error.startswith("timeout: no result within 3 s"), rec.error
    assert "| oracle | 0/1 (0%) |" in (out / "table.md").read_text()


def test_reuse_takes_finished_episodes_of_the_same_method_from_another_folder(
    tmp_path: Path,
) -> None:
    first, second = tmp_path / "a", tmp_path / "b"
    args = ["--seeds", "1000000", "--methods", "oracle", "--size", "64"]
    # Folder a: one finished oracle episode (its eval.json written by a run that timed out).
    r = _eval(*args, "--out", str(first), "--episode-timeout-s", "1", "--no-plots")
    assert r.returncode == 0, r.stderr
    write_record(first, EpisodeRecord("oracle", 1000000, True, "crossed", 0, 44.0, 5))
    r = _eval(*args, "--out", str(second), "--reuse", str(first), "--no-plots")
    assert r.returncode == 0, r.stderr
    assert "reused 1 finished episode" in r.stdout and "0 to fly" in r.stdout
    assert "| oracle | 1/1 (100%) |" in (second / "table.md").read_text()
    # Another camera size is another experiment: refused.
    r = _eval(
        "--seeds", "1000000", "--methods", "oracle", "--size", "96",
        "--out", str(tmp_path / "c"), "--reuse", str(first),
    )  # fmt: skip
    assert r.returncode == 2 and "another mission or size" in r.stderr
