"""Reach missions end to end: the simulated xArm agent in its own process, the core (the same
``fly`` as ``i2s-flight mission``) in this one, over loopback Zenoh, in lockstep.

- Per task, one agent process serves ten seeded episodes (reset between them); with the
  oracle foresight at least 8 of 10 reach the pre-grasp pose (3 cm, 0.03, no collision:
  the agent's judge, right after imagine_servo).
- The real ``i2s-flight mission reach_red_cube.yaml`` CLI starts its own agent and exits 0;
  SIGINT during the servo stops the arm and exits 1.
- Validation: the shipped missions, and the kind's skills (drone skills refused in an arm
  mission and the other way round) with file:line.

Zenoh TCP 18050-18079 on 127.0.0.1 belong to this module.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

import pytest
import yaml

from i2s_flight.app.embedded_agent import PORTS_ENV, EmbeddedAgent, agent_options
from i2s_flight.app.flier import EXIT_FAILED, EXIT_INVALID, EXIT_OK, FlyOptions
from i2s_flight.app.fly import fly
from manipulation.tasks import get_task
from mission_skills.schema import MISSIONS_DIR, MissionError, load_mission, parse_mission
from mission_skills.schema_arm import ArmMission, Grasp

TASKS = ("red_cube", "charger", "window", "sorter_round", "stack_top")
SEEDS = range(10)
ROOT = Path(__file__).resolve().parents[2]


def _oracle_mission(task: str, tmp: Path) -> Path:
    """The shipped mission flown with the privileged oracle, at the mission's step sizes."""
    data = yaml.safe_load((MISSIONS_DIR / f"reach_{task}.yaml").read_text())
    steps = {k: data["foresight"]["options"][k] for k in ("step_m", "step_rad")}
    data["foresight"] = {"backend": "oracle", "options": steps}
    path = tmp / f"reach_{task}_oracle.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _summary(out: Path) -> dict[str, Any]:
    (run,) = sorted(out.iterdir())
    return dict(json.loads((run / "summary.json").read_text()))


@pytest.mark.flight
@pytest.mark.timeout(300)
@pytest.mark.parametrize("task", TASKS)
def test_oracle_reaches_in_at_least_8_of_10_seeds(
    task: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv(PORTS_ENV, "18050-18069")
    path = _oracle_mission(task, tmp_path)
    mission = load_mission(path)
    assert isinstance(mission, ArmMission)
    rows = []
    with EmbeddedAgent(agent_options(mission, task)) as agent:
        for seed in SEEDS:
            t0 = time.monotonic()
            out = tmp_path / f"seed{seed}"
            code = fly(
                FlyOptions(
                    path=path,
                    connect=agent.zenoh_endpoint,
                    seed=seed,
                    out=out,
                    live=False,
                    plots=False,
                )
            )
            s = _summary(out)
            judge = s.get("judge") or {}
            rows.append((seed, s["outcome"], code, judge, time.monotonic() - t0, s))
    print(f"\n{task}: seed outcome exit lin_err_m rot_err wall_s")
    for seed, outcome, code, judge, wall, _ in rows:
        print(
            f"  {seed} {outcome} {code} {judge.get('lin_err_m', float('nan')):.4f} {judge.get('rot_err', float('nan')):.4f} {wall:.1f}"
        )
    reached = [r for r in rows if r[1] == "reached"]
    assert len(reached) >= 8, [(r[0], r[1], r[5].get("failure")) for r in rows]
    for seed, outcome, code, judge, _, s in rows:
        assert s["task"] == task and s["seed"] == seed and s["simulated"]
        assert s["world"]["task"] == task and s["world"]["seed"] == seed, "the agent was reset"
        assert code == (EXIT_OK if outcome == "reached" else EXIT_FAILED)
        if outcome == "reached":
            assert judge["lin_err_m"] < 0.03 and judge["rot_err"] < 0.03 and not judge["contacts"]
            steps = s["report"]["steps"]
            assert [st["skill"] for st in steps] == ["imagine_servo", "grasp"]
            assert steps[1]["ok"], steps[1]


#: Fresh held-out scenes for the shipped editor: no model, setting or threshold was chosen
#: on them (the evaluation in docs/results.md flies 1000000-1000009).
LEARNED_SEEDS = range(1_000_010, 1_000_013)
LEARNED_MIN_REACHED = 10  # of 15


@pytest.mark.flight
@pytest.mark.timeout(1200)
def test_the_shipped_editor_reaches_fresh_held_out_scenes(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The shipped missions as they are: the learned ``reach_warp`` editor (models/reach),
    the agent serving nothing privileged (no renders, no true pose in the frames)."""
    monkeypatch.setenv(PORTS_ENV, "18050-18069")
    rows = []
    for task in TASKS:
        path = MISSIONS_DIR / f"reach_{task}.yaml"
        mission = load_mission(path)
        assert isinstance(mission, ArmMission)
        with EmbeddedAgent(agent_options(mission, task, privileged=False)) as agent:
            for seed in LEARNED_SEEDS:
                out = tmp_path / f"{task}-{seed}"
                opts = FlyOptions(
                    path=path, connect=agent.zenoh_endpoint, seed=seed, out=out, live=False,
                    plots=False,
                )  # fmt: skip
                code = fly(opts)
                rows.append((task, seed, code, _summary(out)))
    print("\ntask seed outcome exit lin_err_m rot_err")
    for task, seed, code, s in rows:
        j = s.get("judge") or {}
        print(f"  {task} {seed} {s['outcome']} {code} {j.get('lin_err_m')} {j.get('rot_err')}")
        assert s["foresight"] == "reach_warp"
        assert code == (EXIT_OK if s["outcome"] == "reached" else EXIT_FAILED)
        if s["outcome"] == "reached":
            assert j["lin_err_m"] < 0.03 and j["rot_err"] < 0.03 and not j["contacts"]
    reached = sum(s["outcome"] == "reached" for *_, s in rows)
    assert reached >= LEARNED_MIN_REACHED, [(t, sd, s["outcome"]) for t, sd, _, s in rows]


@pytest.mark.timeout(180)
def test_the_cli_starts_its_agent_and_reaches(tmp_path: Path) -> None:
    env = dict(os.environ, **{PORTS_ENV: "18070-18079"})
    mission = MISSIONS_DIR / "reach_red_cube.yaml"
    seed = "1000002"  # held out; the shipped learned editor (a seed it reaches)
    cmd = [sys.executable, "-m", "i2s_flight.app.cli", "mission", str(mission), "--seed", seed]
    res = subprocess.run(
        [*cmd, "--no-live", "--out", str(tmp_path)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=170,
    )
    assert res.returncode == EXIT_OK, res.stdout[-3000:] + res.stderr[-3000:]
    s = _summary(tmp_path)
    assert s["outcome"] == "reached" and s["exit_code"] == 0
    assert s["connection"].startswith("tcp/127.0.0.1:180"), "the embedded agent's own port"
    # The learned editor flew it, and the agent served nothing privileged.
    assert s["foresight"] == "reach_warp" and s["sim_privileged"] is False
    run = Path(s["run_dir"])
    from i2s_flight.app.flightlog import read_log

    records = read_log(run / "flight.jsonl")
    kinds = {r["kind"] for r in records}
    assert {"servo", "setpoint", "subgoal", "skill", "telemetry"} <= kinds
    assert len([r for r in records if r["kind"] == "setpoint"]) == s["setpoints_sent"]
    assert sorted(p.name for p in (run / "images" / "subgoals").iterdir())[0] == "000.png"
    grasp = s["report"]["steps"][1]
    assert grasp["skill"] == "grasp" and grasp["ok"] and grasp["data"]["lift_m"] > 0.04


@pytest.mark.timeout(120)
def test_sigint_during_the_servo_stops_the_arm_and_exits_1(tmp_path: Path) -> None:
    env = dict(os.environ, **{PORTS_ENV: "18070-18079"})
    # A slow copy of the mission, so the reach cannot end before the signal lands.
    data = yaml.safe_load((MISSIONS_DIR / "reach_window.yaml").read_text())
    data["safety"]["max_speed_m_s"] = 0.03
    data["safety"]["max_rate_rad_s"] = 0.1
    mission = tmp_path / "reach_window_slow.yaml"
    mission.write_text(yaml.safe_dump(data, sort_keys=False))
    cmd = [sys.executable, "-m", "i2s_flight.app.cli", "mission", str(mission), "--seed", "1"]
    proc = subprocess.Popen(
        [*cmd, "--no-live", "--no-plots", "--out", str(tmp_path / "runs")],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    lines: list[str] = []
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.append(line)
            # The stream starts as the servo does; the throttled progress lines (one per 2 s
            # of wall time) can miss a reach that is over in two seconds.
            if "twist stream started" in line:
                proc.send_signal(signal.SIGINT)
                break
        out, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    text = "".join(lines) + out
    assert proc.returncode == EXIT_FAILED, text[-3000:]
    s = _summary(tmp_path / "runs")
    assert "SIGINT" in s["report"]["failure"] and s["report"]["safe_end"] == "stopped", s["report"]


# --- validation -----------------------------------------------------------------------------


def test_every_shipped_reach_mission_is_an_arm_mission_for_its_task() -> None:
    for task in TASKS:
        m = load_mission(MISSIONS_DIR / f"reach_{task}.yaml")
        assert isinstance(m, ArmMission) and m.kind == "arm"
        assert m.robot.task == task and m.robot.connection == "sim"
        assert m.foresight is not None and m.foresight.backend == "reach_warp"
        assert m.foresight.options["model_dir"] == "models/reach" and m.camera.overhead
        servo, grasp = m.steps
        assert servo.skill == "imagine_servo" and servo.prompt == get_task(task).prompt
        assert isinstance(grasp, Grasp) and grasp.speed_m_s <= m.limits.max_speed_m_s


def test_the_error_example_in_the_comments_is_true(tmp_path: Path) -> None:
    text = (MISSIONS_DIR / "reach_red_cube.yaml").read_text()
    promise = next(
        line for line in text.splitlines() if "reach_red_cube.yaml:" in line and "must be" in line
    )
    line_no = int(promise.split("reach_red_cube.yaml:")[1].split(":")[0])
    lines = text.splitlines()
    assert lines[line_no - 1].strip() == "speed_m_s: 0.03"
    lines[line_no - 1] = lines[line_no - 1].replace("0.03", "-1.0")
    path = tmp_path / "reach_red_cube.yaml"
    path.write_text("\n".join(lines) + "\n")
    with pytest.raises(MissionError) as err:
        load_mission(path)
    assert err.value.issues == (
        f"{path}:{line_no}: steps[1].grasp.speed_m_s: must be > 0, got -1.0",
    )


ARM = """\
name: arm
robot: {connection: sim, task: red_cube}
foresight: {backend: oracle}
steps:
"""


def _issues(text: str) -> tuple[str, ...]:
    with pytest.raises(MissionError) as err:
        parse_mission(textwrap.dedent(text), source="m.yaml")
    return err.value.issues


def test_each_kind_refuses_the_other_kinds_skills_naming_the_line() -> None:
    (msg,) = _issues(ARM + "  - skill: imagine_servo\n    prompt: go\n  - skill: land\n")
    assert msg == (
        "m.yaml:7: steps[1]: 'land' is a skill of a drone mission (vehicle:); "
        "an arm mission (robot:) takes: imagine_servo, grasp"
    )
    (msg,) = _issues("name: d\nsteps:\n  - skill: takeoff\n  - skill: grasp\n  - skill: land\n")
    assert msg.startswith("m.yaml:4: steps[1]: 'grasp' is a skill of an arm mission (robot:); ")
    (msg,) = _issues(
        "name: x\nvehicle: {connection: sitl}\nrobot: {task: red_cube}\nsteps: [{skill: grasp}]\n"
    )
    assert msg == "m.yaml:3: robot: give vehicle: (a drone) or robot: (an arm), not both"


def test_arm_sections_are_checked_field_by_field() -> None:
    issues = _issues(
        """\
        name: arm
        robot: {connection: "tcp/nowhere", kind: ur5}
        safety: {max_speed_m_s: 0.1, max_speed_xy_m_s: 1.0}
        camera: {width: 96, height: 64}
        steps:
          - skill: imagine_servo
            prompt: go
        """
    )
    assert issues[0].startswith("m.yaml:2: robot.kind: expected 'xarm', got 'ur5'")
    assert issues[1].startswith(
        "m.yaml:2: robot.connection: expected 'sim' (start the simulated agent)"
    )
    assert issues[2].startswith(
        "m.yaml:3: safety.max_speed_xy_m_s: unknown field (allowed: max_speed_m_s,"
    )
    assert (
        issues[3] == "m.yaml:4: camera.height: the agent renders square images: expected 96, got 64"
    )
    (msg,) = _issues(
        ARM.replace("foresight: {backend: oracle}\n", "")
        + "  - skill: imagine_servo\n    prompt: go\n"
    )
    assert (
        msg
        == "m.yaml:4: steps[0].imagine_servo: needs a 'foresight:' section (backend: ..., options: ...) in the mission"
    )
    (msg,) = _issues(ARM + "  - skill: grasp\n    speed_m_s: 0.5\n")
    assert msg == "m.yaml:6: steps[0].grasp.speed_m_s: exceeds safety.max_speed_m_s (0.15), got 0.5"


def test_bad_backend_names_exit_2_before_any_agent_starts(tmp_path: Path) -> None:
    path = MISSIONS_DIR / "reach_red_cube.yaml"
    t0 = time.monotonic()
    assert (
        fly(FlyOptions(path=path, foresight="crystal-ball", out=tmp_path, live=False))
        == EXIT_INVALID
    )
    assert (
        fly(FlyOptions(path=path, controller="telepathy", out=tmp_path, live=False)) == EXIT_INVALID
    )
    assert time.monotonic() - t0 < 5.0 and not any(tmp_path.iterdir()), "nothing started"
