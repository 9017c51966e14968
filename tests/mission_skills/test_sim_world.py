"""The world decides success: the embedded SITL starts the mission's ``sim.world`` (or
``--world``), and only a world with a goal (a door) lets its judge veto a mission whose
steps all succeeded. In-process ``fly()`` as ``i2s-flight mission`` runs it: the embedded
SITL in its own process, real MAVLink and Zenoh. Embedded SITL instances 210-213
($I2S_SITL_INSTANCES).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from i2s_flight.app.flier import EXIT_FAILED, EXIT_INVALID, EXIT_OK, FlyOptions
from i2s_flight.app.fly import fly

HOP = """\
name: hop
sim:
  world: {world}
vehicle: {{connection: sitl}}
camera: {{width: 64, height: 64, fps: 15}}
steps:
  - skill: takeoff
    alt_m: 1.0
  - skill: hold
    duration_s: 1.0
  - skill: land
"""


@pytest.fixture(autouse=True)
def _instances(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("I2S_SITL_INSTANCES", "210-213")


def _fly(tmp_path: Path, mission_world: str, **kw: Any) -> tuple[int, dict[str, Any]]:
    mission = tmp_path / "hop.yaml"
    mission.write_text(HOP.format(world=mission_world))
    out = tmp_path / "runs"
    code = fly(FlyOptions(path=mission, out=out, live=False, plots=False, **kw))
    (run,) = list(out.iterdir())
    summary = json.loads((run / "summary.json").read_text())
    assert summary["exit_code"] == code
    return code, summary


@pytest.mark.timeout(180)
def test_take_off_hold_land_in_the_plain_world_succeeds(tmp_path: Path) -> None:
    code, summary = _fly(tmp_path, "plain")
    assert [s["skill"] for s in summary["report"]["steps"]] == ["takeoff", "hold", "land"]
    assert summary["ok"] is True
    assert summary["world"] == "plain"  # the mission's world, not the door
    assert summary["sitl"]["world"]["name"] == "plain"  # the judge's record, from the SITL
    assert summary["outcome"] == "completed"
    assert code == EXIT_OK


@pytest.mark.timeout(180)
def test_a_door_world_still_fails_the_mission_that_does_not_cross(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    # The mission says plain; --world puts it in front of a door, which it never crosses.
    code, summary = _fly(tmp_path, "plain", world="door-easy")
    assert summary["ok"] is True  # every step succeeded
    assert summary["world"] == "door-easy" and summary["sitl"]["world"]["name"] == "door-easy"
    # Issue 18, case 2: the outcome says what happened, not "running".
    assert summary["outcome"] == "not_crossed"
    assert "m short of the door plane" in summary["outcome_detail"]
    assert code == EXIT_FAILED
    captured = capsys.readouterr()
    out = captured.out + captured.err
    assert "mission hop: not crossed: " in out and "short of the door plane" in out
    assert "(exit 1)" in out


def test_an_unknown_world_on_the_command_line_is_refused_before_flying(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mission = tmp_path / "hop.yaml"
    mission.write_text(HOP.format(world="plain"))
    code = fly(FlyOptions(path=mission, out=tmp_path / "runs", world="moon", live=False))
    assert code == EXIT_INVALID
    err = capsys.readouterr().err
    assert "--world: unknown 'moon'" in err and "plain" in err
    assert not (tmp_path / "runs").exists()
