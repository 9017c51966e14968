"""A short soak, end to end: ``python -m soak --minutes 1`` in a child process against the
real lockstep SITL, then its printed report. Slow (60-150 s of wall: a minute of missions,
the last one aborted at the deadline and landed, plus start-up), so marked ``slow``.

The memory bound is relaxed here: in the first minute the app is still importing and
warming caches; the 10-minute soak (``make soak``) holds it to 1 MB/min."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
ROWS = (
    "setpoints within limits",
    "hold after a fault",
    "hold while the camera is out",
    "silent after link lost",
    "no unexplained failsafe",
    "memory flat (app)",
    "memory flat (shim)",
    "missions end safe",
)


@pytest.mark.slow
@pytest.mark.timeout(400)
def test_one_minute_soak_prints_its_report_and_every_invariant_holds(tmp_path: Path) -> None:
    out = tmp_path / "soak"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "soak",
            "--minutes",
            "1",
            "--seed",
            "3",
            "--out",
            str(out),
            "--rss-period-s",
            "2",
            "--max-rss-slope",
            "60",
        ],
        cwd=ROOT,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
        capture_output=True,
        text=True,
        timeout=380,
    )
    text = proc.stdout
    assert proc.returncode == 0, f"exit {proc.returncode}\n{text}\n{proc.stderr[-3000:]}"
    # Progress: one line per mission start and end, one per fault.
    assert "mission 0 start" in text and "mission 0 end" in text
    for row in ROWS:
        assert row in text, f"report row {row!r} missing:\n{text}"
    assert "all invariants hold" in text
    report = json.loads((out / "report.json").read_text())
    assert [r["name"] for r in report] == list(ROWS)
    assert all(r["ok"] for r in report)
    by_name = {r["name"]: r for r in report}
    assert by_name["setpoints within limits"]["checked"] > 100  # it really flew
    assert by_name["memory flat (app)"]["checked"] >= 20
    # The logs the report was made from are all there.
    soak = [json.loads(line) for line in (out / "soak.jsonl").read_text().splitlines()]
    kinds = {r["kind"] for r in soak}
    assert {"config", "mission_start", "mission_end", "rss", "soak_end"} <= kinds
    starts = [r for r in soak if r["kind"] == "fault_start"]
    ends = {r["fault_id"] for r in soak if r["kind"] == "fault_end"}
    assert {r["fault_id"] for r in starts} == ends, "every fault logged with a start and an end"
    assert all(isinstance(r["wall_s"], float) for r in starts)
