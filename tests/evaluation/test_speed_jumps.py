"""evaluation.speed_jumps on a flight log written line by line as the app writes it."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from evaluation.speed_jumps import command_changes_m_s, main


def _log(path: Path, records: list[dict[str, object]]) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(r) + "\n" for r in records), encoding="utf-8")
    return path


def test_changes_are_counted_within_a_subgoal_only(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    def servo(t: float, sub: int, vx: float) -> dict[str, object]:
        return {"t_s": t, "kind": "servo", "subgoal": sub, "v_m_s": [vx, 0.0, 0.0]}

    log = _log(
        tmp_path / "run" / "flight.jsonl",
        [
            servo(0.0, 0, 0.0),
            servo(0.1, 0, 0.05),
            servo(0.2, 0, 0.30),
            {"t_s": 0.25, "kind": "subgoal", "subgoal": 1},
            servo(0.3, 1, -0.5),
            servo(0.4, 1, -0.45),
        ],  # fmt: skip
    )
    assert command_changes_m_s(log) == pytest.approx([0.05, 0.25, 0.05])  # not 0.8 at the switch
    assert main([str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "1 flights, 3 steps" in out and "33.3% over 0.1 m/s" in out
    assert main([str(tmp_path / "empty")]) == 2
