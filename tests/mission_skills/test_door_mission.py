"""The product's main job, end to end: ``i2s-flight mission door_cross.yaml`` in the embedded
SITL (its own process, lockstep), through real MAVLink and real Zenoh.

CI flies a 128x128-camera copy of the shipped mission (the shipped one uses the paper's
256x256; ``-m slow`` flies that one too) so the whole set stays within a few minutes. The
same mission through MAVSDK, in the ArduPilot dialect and with the two baselines is
``-m slow`` (the backends' own flights, tests/autopilot and tests/sitl, stay in CI; the
evaluation flies the baselines). The shipped model's suite flies deterministically
(`--deterministic`: the flights are the same whatever the machine's load).
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import yaml

from i2s_flight.app.flier import EXIT_OK, FlyOptions
from i2s_flight.app.fly import fly
from mission_skills.schema import MISSIONS_DIR

SHIPPED = MISSIONS_DIR / "door_cross.yaml"
SEEDS = (0, 1, 2, 3, 4)  # the machinery checks (door-easy)
# The shipped model's suite: held-out rooms outside the 50 of docs/results.md.
HELD_OUT = (1_000_050, 1_000_051, 1_000_052, 1_000_053, 1_000_054)


def _mission_copy(tmp: Path, size: int) -> Path:
    data = yaml.safe_load(SHIPPED.read_text())
    data["camera"]["width"] = data["camera"]["height"] = size
    path = tmp / f"door_cross_{size}.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _fly(mission: Path, out: Path, world: str = "door-easy", **kw: object) -> dict:
    """One flight; the backend and dialect checks fly the easy layout (their subject is
    the machinery), the oracle suite and the shipped mission the paper-difficulty door."""
    code = fly(FlyOptions(path=mission, out=out, world=world, live=False, plots=False, **kw))  # type: ignore[arg-type]
    runs = sorted(out.iterdir())
    summary = json.loads((runs[-1] / "summary.json").read_text())
    assert summary["exit_code"] == code
    return summary


def _landed(summary: dict) -> bool:
    steps = summary.get("report", {}).get("steps", [])
    return (
        bool(steps)
        and steps[-1]["skill"] == "land"
        and steps[-1]["ok"]
        or "landed" in summary.get("report", {}).get("safe_end", "")
    )


@pytest.fixture(scope="module")
def ci_mission(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _mission_copy(tmp_path_factory.mktemp("missions"), 128)


@pytest.fixture(scope="module")
def shipped_runs(ci_mission: Path, tmp_path_factory: pytest.TempPathFactory) -> dict[int, dict]:
    """The shipped mission as `make fly` flies it (the learned warp model), on the paper's
    door world, held-out rooms."""
    out = tmp_path_factory.mktemp("runs")
    return {
        seed: _fly(ci_mission, out / f"seed{seed}", "door", seed=seed, deterministic=True)
        for seed in HELD_OUT
    }


@pytest.mark.flight
@pytest.mark.timeout(1200)  # the fixture flies all five seeds
def test_the_shipped_model_crosses_the_door_in_at_least_four_of_five_held_out_rooms(
    shipped_runs: dict[int, dict],
) -> None:
    rows = [
        (s, r["outcome"], r["exit_code"], r.get("sitl", {}).get("t_s"))
        for s, r in shipped_runs.items()
    ]
    print("\nseed outcome exit sim_time_s")
    for row in rows:
        print(*row)
    crossed = sum(r["outcome"] == "crossed" for r in shipped_runs.values())
    assert crossed >= 4, rows
    for r in shipped_runs.values():
        assert r["foresight"] == "warp"
        # Nothing privileged was served: no true poses in frames, no renders, no world.
        assert r["sitl_privileged"] is False
        if r["outcome"] == "crossed" and r["exit_code"] == EXIT_OK:
            assert _landed(r)
    assert sum(r["exit_code"] == EXIT_OK for r in shipped_runs.values()) >= 4, rows


@pytest.mark.flight
@pytest.mark.timeout(600)
def test_the_oracle_flies_the_paper_door_from_its_drawn_start(
    ci_mission: Path, tmp_path: Path
) -> None:
    r = _fly(ci_mission, tmp_path, "door", seed=HELD_OUT[0], foresight="oracle", deterministic=True)
    assert r["outcome"] == "crossed" and r["exit_code"] == EXIT_OK, r.get("report")
    assert r["sitl_privileged"] is True
    # the servo's per-subgoal figures reach the summary as records (issue 15)
    (step,) = [s for s in r["report"]["steps"] if s["skill"] == "imagine_servo"]
    servo = step["data"]["servo"]
    assert servo and all(isinstance(s, dict) and s["steps"] > 0 for s in servo)
    assert step["data"]["servo_s"] == pytest.approx(sum(s["duration_s"] for s in servo))
    assert any(s["reached"] for s in servo)


@pytest.mark.flight
@pytest.mark.timeout(1200)
def test_every_setpoint_of_a_flight_is_logged_with_the_governor(
    shipped_runs: dict[int, dict],
) -> None:
    from i2s_flight.app.flightlog import read_log

    summary = shipped_runs[HELD_OUT[0]]
    records = read_log(Path(summary["run_dir"]) / "flight.jsonl", kinds=("setpoint",))
    assert len(records) == summary["setpoints_sent"] > 100


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_mavsdk_backend_flies_the_mission(ci_mission: Path, tmp_path: Path) -> None:
    r = _fly(ci_mission, tmp_path, seed=SEEDS[1], autopilot="mavsdk")
    assert r["outcome"] == "crossed", r.get("failure") or r.get("report")
    assert r["exit_code"] == EXIT_OK


@pytest.mark.slow
@pytest.mark.timeout(600)
def test_ardupilot_dialect_flies_the_mission(ci_mission: Path, tmp_path: Path) -> None:
    r = _fly(ci_mission, tmp_path, seed=SEEDS[2], sitl_autopilot="ardupilot")
    assert r["outcome"] == "crossed", r.get("failure") or r.get("report")
    assert r["exit_code"] == EXIT_OK


@pytest.mark.slow
@pytest.mark.timeout(600)
@pytest.mark.parametrize(
    ("foresight", "controller"), [("final-image", "rtvs"), ("final-image", "cam-axis")]
)
def test_baselines_run_through_the_same_machinery(
    ci_mission: Path, tmp_path: Path, foresight: str, controller: str
) -> None:
    """The paper's RTVS-with-the-true-final-image and Cam-Axis baselines: their success may
    be low (reported, not asserted); they must fly the mission and end on the ground."""
    r = _fly(ci_mission, tmp_path, seed=SEEDS[3], foresight=foresight, controller=controller)
    print(f"\nbaseline {controller}+{foresight}: outcome={r['outcome']} exit={r['exit_code']}")
    assert r["outcome"] in ("crossed", "collision", "not_crossed", "out_of_bounds")
    assert r["exit_code"] in (0, 1)
    if r["outcome"] != "collision":
        assert _landed(r), r.get("report")


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_shipped_256px_mission_crosses(tmp_path: Path) -> None:
    r = _fly(SHIPPED, tmp_path, "door", seed=1_000_007)  # as `make fly` does
    assert r["outcome"] == "crossed" and r["exit_code"] == EXIT_OK
