"""The pure parts of the reach evaluation: port ranges per worker, the judge's rotation
error in degrees, records from a run folder, the table, the per-method missions, the
worker pool's slots and failures, and a folder's identity as tasks are added."""

from __future__ import annotations

import json
import math
import threading
import time
from pathlib import Path

import pytest
import yaml

from evaluation.episodes import MissionRun
from evaluation.folder import check_folder
from evaluation.methods import parse_methods
from evaluation.pool import Job, run_jobs
from evaluation.ports import worker_port_ranges
from evaluation.reach import parse_tasks, reach_method_mission, shipped_tasks
from evaluation.reach_episodes import ReachRecord, reach_record
from evaluation.reach_report import reach_table, summarise_reach
from evaluation.stats import quat_chord_to_deg
from mission_skills.schema import MISSIONS_DIR


def test_each_worker_gets_its_own_port_range() -> None:
    assert worker_port_ranges("18300-18399", 2) == ["18300-18349", "18350-18399"]
    assert worker_port_ranges("18300-18399", 3) == ["18300-18332", "18333-18365", "18366-18398"]
    with pytest.raises(ValueError, match="too few for 30 job"):
        worker_port_ranges("18300-18399", 30)
    for bad in ("x-y", "5-3", "0-10"):
        with pytest.raises(ValueError, match="--agent-ports"):
            worker_port_ranges(bad, 1)


def test_quaternion_difference_norm_in_degrees() -> None:
    # A rotation by theta about z: q = (0, 0, sin(theta/2), cos(theta/2)) against identity.
    for deg in (0.0, 1.0, 3.4, 30.0, 179.0):
        th = math.radians(deg)
        d = math.hypot(math.sin(th / 2), 1.0 - math.cos(th / 2))
        assert quat_chord_to_deg(d) == pytest.approx(deg, abs=1e-9)
    assert 3.4 < quat_chord_to_deg(0.03) < 3.5  # the judge's tolerance
    with pytest.raises(ValueError):
        quat_chord_to_deg(-0.1)


def _run(tmp: Path, summary: dict | None, code: int | None, error: str = "") -> MissionRun:
    run_dir = tmp / "run"
    run_dir.mkdir(exist_ok=True)
    if summary is not None:
        (run_dir / "summary.json").write_text(json.dumps(summary))
    return MissionRun(run_dir, code, error, 12.34)


def _summary(status: str, lin: float, rot: float, contacts: list[str] = ()) -> dict:  # type: ignore[assignment]
    judge = {"status": status, "lin_err_m": lin, "rot_err": rot, "contacts": list(contacts)}
    servo = {"skill": "imagine_servo", "t_start_s": 0.5, "t_end_s": 4.1, "data": {"subgoals": 2}}
    return {"outcome": status, "judge": judge, "report": {"failure": "", "steps": [servo]}}


def test_records_from_run_folders(tmp_path: Path) -> None:
    ok = reach_record("oracle", "red_cube", 7, _run(tmp_path, _summary("reached", 0.01, 0.02), 0))
    assert ok.success and ok.outcome == "reached" and ok.subgoals == 2
    assert ok.servo_time_s == pytest.approx(3.6) and ok.lin_err_m == 0.01
    assert ok.rot_err_deg == pytest.approx(quat_chord_to_deg(0.02)) and ok.wall_s == 12.3
    missed = reach_record("cam-axis", "window", 7, _run(tmp_path, _summary("running", 0.2, 0.1), 1))
    assert not missed.success and missed.outcome == "missed" and missed.lin_err_m == 0.2
    hit = _summary("collision", 0.4, 0.07, ["table"])
    coll = reach_record("cam-axis", "window", 7, _run(tmp_path, hit, 1))
    assert coll.outcome == "collision" and coll.contacts == ["table"]
    (tmp_path / "run" / "summary.json").unlink()
    gone = reach_record("oracle", "charger", 7, _run(tmp_path, None, -9, "exit -9: killed"))
    assert gone.outcome == "crashed" and gone.error == "exit -9: killed" and gone.lin_err_m is None


def test_rows_per_task_and_overall() -> None:
    def rec(m: str, t: str, ok: bool, lin: float | None, out: str = "reached") -> ReachRecord:
        return ReachRecord(m, t, 1, ok, out if ok else out, 0, lin_err_m=lin, rot_err=0.01,
                           rot_err_deg=1.0, servo_time_s=4.0 if ok else None)  # fmt: skip

    recs = [
        rec("oracle", "red_cube", True, 0.01),
        rec("oracle", "window", True, 0.03),
        rec("cam-axis", "red_cube", False, 0.2, "collision"),
        ReachRecord("cam-axis", "window", 1, False, "crashed", None, error="boom"),
    ]
    rows = summarise_reach(
        recs, {"oracle": "oracle", "cam-axis": "cam-axis"}, ["red_cube", "window"]
    )
    assert [(r.task, r.method, r.successes, r.episodes) for r in rows] == [
        ("red_cube", "oracle", 1, 1),
        ("red_cube", "cam-axis", 0, 1),
        ("window", "oracle", 1, 1),
        ("window", "cam-axis", 0, 1),
        ("all", "oracle", 2, 2),
        ("all", "cam-axis", 0, 2),
    ]
    overall = {r.method: r for r in rows if r.task == "all"}
    assert overall["oracle"].mean_lin_err_cm == pytest.approx(2.0)
    assert overall["cam-axis"].mean_lin_err_cm == pytest.approx(20.0)  # the crash has none
    assert (overall["cam-axis"].collisions, overall["cam-axis"].crashed) == (1, 1)
    table = reach_table(rows, [1], ["red_cube", "window"])
    assert (
        "| **all** | oracle | 2/2 (100%) | 0.34-1.00 | 0 | 0 | 2.0 | 0.010 | 1.0 | 4.0 |" in table
    )
    assert "| window | cam-axis | 0/1 (0%) | 0.00-0.79 | 0 | 1 | - | - | - | - |" in table


def test_reach_missions_per_method(tmp_path: Path) -> None:
    base = yaml.safe_load((MISSIONS_DIR / "reach_red_cube.yaml").read_text())
    oracle, cam = parse_methods("oracle,cam-axis")
    data = reach_method_mission(base, oracle, 64)
    assert data["foresight"] == {"backend": "oracle", "options": {"step_m": 0.1, "step_rad": 0.2}}
    assert data["camera"]["width"] == 64
    data = reach_method_mission(base, cam, None)
    assert data["foresight"]["backend"] == "final-image"
    step = data["steps"][0]
    assert step["controller"] == "cam-axis" and "controller_options" not in step  # RTVS's
    assert base["steps"][0]["controller_options"]["depth"] == "true"  # the base is untouched
    # A multi-view ip2p model (one auxiliary view) gets the overhead camera.
    from i2s_flight.foresight import models

    model = tmp_path / "mv" / "model"
    for part in models.PIPELINE_PARTS:
        (model / part).mkdir(parents=True)
    (model / "model_index.json").write_text("{}")
    manifest = {"format": models.MANIFEST_FORMAT, "version": models.MANIFEST_VERSION}
    (model / models.MANIFEST).write_text(
        json.dumps({**manifest, "config": "tiny", "n_aux_views": 1})
    )
    (ip2p,) = parse_methods(f"ip2p:{model}")
    data = reach_method_mission(base, ip2p, None)
    assert data["camera"]["overhead"] is True and data["steps"][0]["controller"] == "rtvs"
    (pd,) = parse_methods(f"pose-diffusion:{model}")
    with pytest.raises(ValueError, match="arm missions do not have"):
        reach_method_mission(base, pd, None)
    # A reach_warp model reads the overhead view when it is multi-view, and only then.
    for views in (1, 2):
        folder = tmp_path / f"rw{views}"
        folder.mkdir()
        (folder / "config.json").write_text(json.dumps({"kind": "i2s-reach-warp", "views": views}))
        (rw,) = parse_methods(f"reach-warp:{folder}")
        data = reach_method_mission(base, rw, None)
        assert data["foresight"]["backend"] == "reach_warp"
        assert data["foresight"]["options"]["model_dir"] == str(folder)
        assert data["camera"]["overhead"] is (views == 2)


def test_tasks_by_name() -> None:
    assert set(shipped_tasks()) == {"red_cube", "charger", "window", "sorter_round", "stack_top"}
    assert parse_tasks("all") == shipped_tasks()
    assert parse_tasks("window,red_cube") == ["window", "red_cube"]
    for bad, msg in (
        ("nope", "unknown task 'nope'; known: all, charger"),
        ("window,window", "twice"),
    ):
        with pytest.raises(ValueError, match=msg):
            parse_tasks(bad)


def test_pool_slots_are_never_shared_and_runner_bugs_are_failures() -> None:
    busy: set[int] = set()
    seen: list[int] = []
    lock = threading.Lock()

    def work(i: int):  # type: ignore[no-untyped-def]
        def run(slot: int) -> ReachRecord:
            with lock:
                assert slot not in busy, "two episodes in one slot"
                busy.add(slot)
                seen.append(slot)
            time.sleep(0.02)
            with lock:
                busy.discard(slot)
            if i == 3:
                raise RuntimeError("runner bug")
            return ReachRecord("m", "t", i, True, "reached", 0)

        return Job(
            f"m t seed {i}",
            run,
            lambda err: ReachRecord("m", "t", i, False, "crashed", None, error=err),
        )

    saved: list[ReachRecord] = []
    lines: list[str] = []
    run_jobs([work(i) for i in range(6)], 2, saved.append, lines.append)
    assert sorted(r.seed for r in saved) == list(range(6)) and set(seen) == {0, 1}
    (bad,) = [r for r in saved if not r.success]
    assert bad.seed == 3 and bad.outcome == "crashed" and bad.error == "RuntimeError: runner bug"
    assert len(lines) == 6 and lines[-1].startswith("[6/6] ")


def test_a_folder_may_gain_tasks_but_not_change_one(tmp_path: Path) -> None:
    ident = {
        "task": "reach",
        "missions": {"red_cube": "a"},
        "size": None,
        "methods": {"oracle": "oracle"},
    }
    check_folder(tmp_path, ident)
    check_folder(tmp_path, {**ident, "missions": {"window": "b"}})  # a task added
    stored = json.loads((tmp_path / "eval.json").read_text())["identity"]
    assert stored["missions"] == {"red_cube": "a", "window": "b"}
    with pytest.raises(ValueError, match="missions differ"):
        check_folder(tmp_path, {**ident, "missions": {"red_cube": "changed"}})


def test_eval_doc_takes_a_reach_folder(tmp_path: Path) -> None:
    from evaluation.reach_report import write_reach_results
    from evaluation.results_doc import write_results_doc

    out = tmp_path / "reach-heldout"
    out.mkdir()
    ident = {"task": "reach", "size": None, "methods": {"oracle": "oracle"}}
    (out / "eval.json").write_text(json.dumps({"identity": ident}))
    recs = [
        ReachRecord("oracle", t, 1000000, True, "reached", 0, 0.01, 0.01, 1.1, 3.0)
        for t in ("red_cube", "window")
    ]
    write_reach_results(
        out, recs, {"oracle": "oracle"}, [1000000], ["red_cube", "window"], plots=False
    )
    text = write_results_doc([out], tmp_path / "results.md").read_text()
    cmd = "i2s-flight eval reach --seeds 1000000-1000000 --tasks red_cube,window --methods oracle"
    assert cmd in text and "| **all** | oracle | 2/2 (100%) |" in text
