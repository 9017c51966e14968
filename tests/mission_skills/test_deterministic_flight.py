"""``i2s-flight mission --deterministic``: the same seed flies the same flight, bit for bit,
even with the machine loaded in between (real SITL process, real MAVLink and Zenoh)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest
import yaml

from i2s_flight.app.flier import EXIT_INVALID, EXIT_OK, FlyOptions
from i2s_flight.app.fly import fly
from mission_skills.schema import MISSIONS_DIR

SEED = 1000003


def _short_mission(tmp: Path) -> Path:
    data = yaml.safe_load((MISSIONS_DIR / "door_cross.yaml").read_text())
    data["camera"]["width"] = data["camera"]["height"] = 64
    # The oracle: its renders go over the shim's queryable, the most timing-sensitive path.
    data["foresight"] = {"backend": "oracle", "options": {}}
    data["steps"] = [
        {"skill": "takeoff", "alt_m": 1.2},
        {"skill": "hold", "duration_s": 0.5},
        {
            "skill": "imagine_servo",
            "prompt": "cross the door",
            "eps_phi": 650,
            "eps_p": 200,
            "subgoal_budget": 2,
            "servo_max_steps": 40,
            "controller": "rtvs",
            "timeout_s": 60,
        },
        {"skill": "land"},
    ]
    path = tmp / "door_short.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _fly(mission: Path, out: Path, **kw: Any) -> tuple[int, Path]:
    code = fly(
        FlyOptions(
            path=mission, out=out, seed=SEED, world="door-easy", live=False, plots=False, **kw
        )
    )
    return code, sorted(p for p in out.iterdir() if p.is_dir())[-1]


def _trace(run: Path) -> dict[str, Any]:
    """What must repeat: every servo step (timings aside), every subgoal, every setpoint
    the governor let out, and where the simulator's judge saw the vehicle."""
    servo, subgoals, setpoints = [], [], []
    for line in (run / "flight.jsonl").read_text().splitlines():
        rec = json.loads(line)
        kind = rec.get("kind")
        if kind == "servo":
            rec.pop("timings_s", None)
            servo.append(rec)
        elif kind == "subgoal":
            rec.get("info", {}).pop("latency_s", None)  # wall time
            subgoals.append(rec)
        elif kind == "setpoint":
            setpoints.append({k: v for k, v in rec.items() if k != "wall_s"})
    judge = json.loads((run / "judge.json").read_text())
    summary = json.loads((run / "summary.json").read_text())
    return {
        "servo": servo,
        "subgoals": subgoals,
        "setpoints": setpoints,
        "judge": {k: judge.get(k) for k in ("outcome", "t_s", "p_ned_m", "steps")},
        "report": summary["report"]["steps"],
        "frame_clock": summary["frame_clock"],
    }


def test_the_same_seed_flies_the_same_flight_under_load(tmp_path: Path) -> None:
    mission = _short_mission(tmp_path)
    code_a, run_a = _fly(mission, tmp_path / "a", deterministic=True)
    # The second flight shares the machine with a busy process: the wall clock changes,
    # the flight must not.
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        code_b, run_b = _fly(mission, tmp_path / "b", deterministic=True)
    finally:
        hog.kill()
        hog.wait()
    a, b = _trace(run_a), _trace(run_b)
    assert code_a == code_b
    assert a["judge"]["outcome"] == "running"  # no forward skill: it never reaches the door
    assert len(a["servo"]) >= 20 and len(a["subgoals"]) >= 1
    assert a["frame_clock"]["unsettled"] == 0 and a["frame_clock"]["telemetry_sync_misses"] == 0
    assert b["frame_clock"]["unsettled"] == 0 and b["frame_clock"]["telemetry_sync_misses"] == 0
    for key in ("servo", "subgoals", "setpoints", "judge"):
        assert a[key] == b[key], key
    assert [(s["skill"], s["ok"]) for s in a["report"]] == [
        (s["skill"], s["ok"]) for s in b["report"]
    ]


@pytest.mark.parametrize(
    ("kw", "message"),
    [
        ({"connect": "udpin://0.0.0.0:14999"}, "needs the embedded SITL"),
        ({"autopilot": "mavsdk"}, "needs autopilot: mavlink"),
    ],
)
def test_deterministic_without_what_it_needs_is_refused_before_flying(
    tmp_path: Path, kw: dict[str, str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    code = fly(
        FlyOptions(
            path=MISSIONS_DIR / "door_cross.yaml",
            out=tmp_path,
            live=False,
            plots=False,
            deterministic=True,
            **kw,  # type: ignore[arg-type]
        )
    )
    assert code == EXIT_INVALID
    assert message in capsys.readouterr().err
    assert not any(tmp_path.iterdir())  # nothing flown, no run folder


def test_exit_ok_is_still_the_door_crossed() -> None:
    assert EXIT_OK == 0  # the eval reads success from it (evaluation/episodes.py)
