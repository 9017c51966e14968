"""Seeds, methods, statistics and the table: the pure parts of the evaluation."""

from __future__ import annotations

from pathlib import Path

import pytest

from evaluation.door import EvalConfig, method_mission, write_missions
from evaluation.episodes import EpisodeRecord, read_record, record_path, write_record
from evaluation.methods import parse_methods
from evaluation.report import markdown_table, summarise
from evaluation.seeds import parse_seeds, training_seeds
from evaluation.stats import wilson_interval
from mission_skills.schema import MISSIONS_DIR

SHIPPED = MISSIONS_DIR / "door_cross.yaml"


def test_seed_ranges_and_lists() -> None:
    assert parse_seeds("1000000-1000003") == [1000000, 1000001, 1000002, 1000003]
    assert parse_seeds("5, 1-3,2") == [5, 1, 2, 3]
    assert training_seeds([3, 1000000]) == [3]
    for bad in ("", "a-b", "5-3", "1,,2", "-4"):
        with pytest.raises(ValueError, match="--seeds"):
            parse_seeds(bad)


def test_methods_by_name(tmp_path: Path) -> None:
    (tmp_path / "m1" / "model").mkdir(parents=True)
    ms = parse_methods(f"oracle,rtvs-final,cam-axis,ip2p:{tmp_path / 'm1' / 'model'}")
    assert [m.key for m in ms] == ["oracle", "rtvs-final", "cam-axis", "ip2p-m1"]
    assert ms[2].foresight == "final-image" and ms[2].controller == "cam-axis"
    assert ms[3].foresight_options["model_dir"] == str((tmp_path / "m1" / "model").resolve())
    with pytest.raises(ValueError, match="unknown method 'nope'; known: oracle"):
        parse_methods("oracle,nope")
    with pytest.raises(ValueError, match="no such folder"):
        parse_methods(f"ip2p:{tmp_path / 'missing'}")
    with pytest.raises(ValueError, match="given twice"):
        parse_methods("oracle,oracle")


def test_wilson_interval() -> None:
    lo, hi = wilson_interval(50, 50)
    assert hi == pytest.approx(1.0) and 0.92 < lo < 0.94  # 50/50: [0.929, 1]
    lo, hi = wilson_interval(0, 10)
    assert lo == 0.0 and 0.27 < hi < 0.28
    lo, hi = wilson_interval(5, 10)
    assert lo < 0.5 < hi and abs((0.5 - lo) - (hi - 0.5)) < 1e-9
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_method_mission_swaps_foresight_and_controller() -> None:
    base = {
        "name": "door_cross",
        "foresight": {"backend": "oracle", "options": {}},
        "camera": {"width": 256, "height": 256},
        "steps": [
            {"skill": "takeoff", "alt_m": 1.2},
            {"skill": "imagine_servo", "controller": "rtvs"},
        ],
    }
    (m,) = parse_methods("cam-axis")
    data = method_mission(base, m, 128)
    assert data["foresight"]["backend"] == "final-image"
    assert data["steps"][1]["controller"] == "cam-axis"
    assert data["camera"]["width"] == data["camera"]["height"] == 128
    assert base["camera"]["width"] == 256  # the base is untouched
    with pytest.raises(ValueError, match="no imagine_servo"):
        method_mission({"steps": [{"skill": "land"}]}, m, None)


def test_a_method_with_its_own_skill_flies_no_align_step(tmp_path: Path) -> None:
    """align takes the foresight's last steps; a policy that replaces imagine_servo
    (pose-diffusion) must not be helped by the mission's foresight after it."""
    base = {
        "foresight": {"backend": "warp", "options": {}},
        "steps": [
            {"skill": "takeoff"},
            {"skill": "imagine_servo", "prompt": "cross the door"},
            {"skill": "align", "prompt": "cross the door"},
            {"skill": "forward", "distance_m": 2.0, "speed_m_s": 0.5},
        ],
    }
    (tmp_path / "p").mkdir()
    (policy,) = parse_methods(f"pose-diffusion:{tmp_path / 'p'}")
    skills = [s["skill"] for s in method_mission(base, policy, None)["steps"]]
    assert skills == ["takeoff", "pose_diffusion", "forward"]
    (oracle,) = parse_methods("oracle")
    skills = [s["skill"] for s in method_mission(base, oracle, None)["steps"]]
    assert skills == ["takeoff", "imagine_servo", "align", "forward"]


def test_a_warp_model_is_flown_with_the_shipped_missions_warp_options(tmp_path: Path) -> None:
    """Regression: ``warp:DIR`` replaced the mission's foresight options by the model folder
    alone, so the eval flew full steps while the shipped mission flies half steps."""
    import yaml

    (tmp_path / "w").mkdir()
    methods = parse_methods(f"warp:{tmp_path / 'w'},oracle")
    paths = write_missions(EvalConfig(seeds=[1000000], methods=methods, out=tmp_path / "out"))
    warp = yaml.safe_load(paths[methods[0].key].read_text())["foresight"]
    shipped = yaml.safe_load(SHIPPED.read_text())["foresight"]["options"]
    assert warp["backend"] == "warp" and warp["options"]["model_dir"] == str(tmp_path / "w")
    assert warp["options"]["step_scale"] == shipped["step_scale"] == 0.5
    assert warp["options"]["arrive_m"] == shipped["arrive_m"]
    oracle = yaml.safe_load(paths["oracle"].read_text())["foresight"]
    assert oracle == {"backend": "oracle", "options": {}}  # another backend keeps none


def _rec(method: str, seed: int, ok: bool, outcome: str, t: float | None = None) -> EpisodeRecord:
    return EpisodeRecord(method, seed, ok, outcome, 0 if ok else 1, time_to_cross_s=t, subgoals=4)


def test_summary_and_table(tmp_path: Path) -> None:
    recs = [
        _rec("oracle", 1, True, "crossed", 40.0),
        _rec("oracle", 2, True, "crossed", 50.0),
        _rec("cam-axis", 1, False, "collision"),
        _rec("cam-axis", 2, False, "crashed"),
    ]
    rows = summarise(recs, {"oracle": "oracle", "cam-axis": "cam-axis"})
    assert [(r.method, r.successes, r.collisions, r.crashed) for r in rows] == [
        ("oracle", 2, 0, 0),
        ("cam-axis", 0, 1, 1),
    ]
    assert rows[0].mean_time_to_cross_s == 45.0
    table = markdown_table(rows, [1, 2])
    assert "| oracle | 2/2 (100%) |" in table and "| cam-axis | 0/2 (0%) |" in table
    # Records round-trip through their files; a torn file reads as missing (redo).
    write_record(tmp_path, recs[0])
    assert read_record(record_path(tmp_path, "oracle", 1)) == recs[0]
    record_path(tmp_path, "oracle", 2).write_text("{not json")
    assert read_record(record_path(tmp_path, "oracle", 2)) is None


def test_method_options_reach_the_backend_and_show_in_the_spec(tmp_path: Path) -> None:
    from evaluation.methods import apply_method_options

    (tmp_path / "m" / "model").mkdir(parents=True)
    ms = parse_methods(f"oracle,ip2p:{tmp_path / 'm' / 'model'}")
    out = apply_method_options(ms, ["ip2p.steps=20", "ip2p.image_guidance=1.5"])
    assert out[0] == ms[0]
    assert out[1].foresight_options["steps"] == 20
    assert out[1].foresight_options["image_guidance"] == 1.5
    assert out[1].spec.endswith("(image_guidance=1.5, steps=20)") and out[1].key == ms[1].key
    for bad, msg in (
        ("steps=20", "KIND.KEY=VALUE"),
        ("nope.x=1", "unknown method"),
        ("cam-axis.x=1", "no cam-axis"),
    ):
        with pytest.raises(ValueError, match=msg):
            apply_method_options(ms, [bad])


def test_servo_figures_in_the_table_also_for_records_from_before_them(tmp_path: Path) -> None:
    """Issue 15: per-subgoal convergence under Table I; an older record (no ``servo``) gets
    them from its run's flight log when `eval doc` rewrites the folder's table."""
    import json

    from evaluation.report import rewrite_table

    run = tmp_path / "runs" / "oracle" / "1"
    run.mkdir(parents=True)
    lines = []
    for k, pes in enumerate(([3000.0, 1500.0, 600.0], [2500.0, 2700.0, 900.0])):
        for i, pe in enumerate(pes):
            lines.append(
                {
                    "kind": "servo",
                    "t_s": 10 * k + 0.1 * i,
                    "subgoal": k,
                    "step": i,
                    "photometric_error": pe,
                    "v_m_s": [0.1 * i, 0.0, 0.0],
                }
            )
    (run / "flight.jsonl").write_text("".join(json.dumps(r) + "\n" for r in lines))
    old = EpisodeRecord("oracle", 1, True, "crossed", 0, 20.0, 2, run_dir=str(run))
    assert old.servo == []
    (tmp_path / "results.json").write_text(
        json.dumps({"seeds": [1], "methods": {"oracle": "oracle"}, "episodes": [old.to_json()]})
    )
    assert rewrite_table(tmp_path)
    table = (tmp_path / "table.md").read_text()
    assert "Servo convergence per subgoal" in table
    row = next(line for line in table.splitlines() if line.startswith("| oracle | 2 |"))
    assert "| 50% |" in row  # one of the two subgoals ended under eps_phi 650
    summary = json.loads((tmp_path / "results.json").read_text())["summary"][0]["servo"]
    assert summary["subgoals"] == 2 and summary["median_final_pe"] == 750.0
    assert summary["median_rise_fall"] == pytest.approx((0.0 + 200 / 1800) / 2)
    # a reach folder (its own report) is left alone
    reach = tmp_path / "reach"
    reach.mkdir()
    (reach / "results.json").write_text(json.dumps({"tasks": ["charger"], "episodes": []}))
    assert not rewrite_table(reach)
