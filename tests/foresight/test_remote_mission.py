"""The door mission flown with ``foresight: remote``, answered by ``i2s-flight foresight
serve`` in its own process over loopback Zenoh; the embedded SITL starts by itself.

1. A tiny random ip2p model (final-image without torch): the subgoals are nonsense, but the
   loop must run, keep to the subgoal budget and land safely.
2. The service is killed (SIGKILL) after the first subgoal: the next one times out, the
   vehicle holds meanwhile, then lands ("held, then landed").

Zenoh TCP ports 17630-17649 (the SITL's own are picked free by the embedded SITL).
"""

from __future__ import annotations

import itertools
import json
import threading
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml

from i2s_flight.app.flier import FlyOptions
from i2s_flight.app.flightlog import read_log
from i2s_flight.app.fly import fly
from mission_skills.schema import MISSIONS_DIR
from tests.foresight._service import ServiceProcess, endpoint, ip2p_options, tiny_model_dir

SIZE = 64
BUDGET = 3
SERVO_STEPS = 30


def _mission(tmp: Path, port: int, *, request_timeout_s: float, timeout_s: float) -> Path:
    """The shipped door mission, made small: a 64x64 camera, the remote foresight, three
    subgoals of at most 30 servo steps, and a short forward leg (the nonsense subgoals may
    leave the vehicle anywhere in front of the wall; 0.3 m keeps it clear)."""
    data = yaml.safe_load((MISSIONS_DIR / "door_cross.yaml").read_text())
    data["camera"]["width"] = data["camera"]["height"] = SIZE
    data["foresight"] = {
        "backend": "remote",
        "options": {
            "endpoint": endpoint(port),
            "request_timeout_s": request_timeout_s,
            "timeout_s": timeout_s,
        },
    }
    for step in data["steps"]:
        if step["skill"] == "imagine_servo":
            # RTVS with one Adam step per control step (upstream's value): its torch
            # optimisation shares the two cores with the model and the SITL here.
            step.update(subgoal_budget=BUDGET, servo_max_steps=SERVO_STEPS, timeout_s=120)
            step["controller_options"] = {"iterations": 1}
        elif step["skill"] == "forward":
            step["distance_m"] = 0.3
        elif step["skill"] == "hold":
            step["duration_s"] = 0.5
    path = tmp / "door_cross_remote.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def _fly(mission: Path, out: Path, seed: int) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    code = fly(
        FlyOptions(path=mission, out=out, live=False, plots=False, seed=seed, world="door-easy")
    )
    (run,) = sorted(out.iterdir())
    summary = json.loads((run / "summary.json").read_text())
    assert summary["exit_code"] == code
    return summary, read_log(run / "flight.jsonl")


def _landed_safely(summary: dict[str, Any]) -> None:
    report = summary.get("report", {})
    steps = report.get("steps", [])
    assert steps, summary
    ended = (
        steps[-1]["skill"] == "land" and steps[-1]["ok"] or "landed" in report.get("safe_end", "")
    )
    assert ended, report
    assert summary["sitl"]["outcome"] not in ("collision", "out_of_bounds"), summary["sitl"]


def _is_zero(cmd: dict[str, Any]) -> bool:
    return max(abs(v) for v in cmd["v_level_frd_m_s"]) < 1e-9 and abs(cmd["yaw_rate_rad_s"]) < 1e-9


def _speed(cmd: dict[str, Any]) -> float:
    return float(np.linalg.norm(cmd["v_level_frd_m_s"]))


def _goal_png(tmp: Path) -> Path:
    path = tmp / "goal.png"
    rgb = np.random.default_rng(0).integers(0, 256, (SIZE, SIZE, 3), dtype=np.uint8)
    cv2.imwrite(str(path), cv2.GaussianBlur(rgb, (9, 9), 3.0))
    return path


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path | None:
    return tiny_model_dir(tmp_path_factory)


def test_door_mission_flies_with_the_remote_foresight(
    tmp_path: Path, model_dir: Path | None
) -> None:
    port = 17630
    backend = (
        ip2p_options(model_dir)
        if model_dir is not None
        else ["--backend", "final-image", "-o", f"image={_goal_png(tmp_path)}"]
    )
    service = ServiceProcess([*backend, "--listen", endpoint(port)])
    try:
        service.wait_ready(120.0)
        summary, records = _fly(
            _mission(tmp_path, port, request_timeout_s=60.0, timeout_s=90.0),
            tmp_path / "runs",
            seed=1,
        )
    finally:
        code = service.stop()
    subgoals = [r for r in records if r["kind"] == "subgoal"]
    servo = [r for r in records if r["kind"] == "servo"]
    print(
        f"\nremote {backend[backend.index('--backend') + 1]}: {len(subgoals)} subgoals, {len(servo)} servo steps, outcome {summary['sitl']['outcome']}, safe_end {summary['report'].get('safe_end')!r}"
    )
    print("round trips s:", [round(r["info"]["round_trip_s"], 3) for r in subgoals])
    assert 1 <= len(subgoals) <= BUDGET, subgoals
    assert all(r["source"].startswith("remote:") for r in subgoals)
    assert servo and max(r["step"] for r in servo) <= BUDGET * SERVO_STEPS
    imagine = next(s for s in summary["report"]["steps"] if s["skill"] == "imagine_servo")
    assert imagine["ok"], imagine  # budget spent or arrived: the loop ran to its end
    _landed_safely(summary)
    # One request per subgoal, and one per look of the align step after the servo.
    looks = [r for r in records if r["kind"] == "event" and r["message"].startswith("align:")]
    assert looks, records
    assert service.served == len(subgoals) + len(looks), service.output()
    assert code == 0, service.output()


def test_service_killed_mid_mission_times_out_holds_then_lands(tmp_path: Path) -> None:
    port = 17631
    runs = tmp_path / "runs"
    service = ServiceProcess(
        [
            "--backend",
            "final-image",
            "-o",
            f"image={_goal_png(tmp_path)}",
            "--listen",
            endpoint(port),
        ]
    )
    done = threading.Event()

    def kill_after_the_first_subgoal() -> None:
        """SIGKILL the service once the flight log holds the first subgoal."""
        while not done.wait(0.05):
            for log in runs.glob("*/flight.jsonl"):
                if '"kind":"subgoal"' in log.read_text():
                    service.kill()
                    return

    killer = threading.Thread(target=kill_after_the_first_subgoal, daemon=True)
    try:
        service.wait_ready(60.0)
        mission = _mission(tmp_path, port, request_timeout_s=4.0, timeout_s=20.0)
        killer.start()
        summary, records = _fly(mission, runs, seed=2)
    finally:
        done.set()
        service.stop()
    assert service.proc.returncode == -9 and service.served == 1, service.output()
    report = summary["report"]
    assert (
        not report["ok"] and "foresight" in report["failure"] and "no subgoal" in report["failure"]
    ), report
    assert report["safe_end"] == "held, then landed", report
    faults = [r for r in records if r["kind"] == "fault"]
    assert any("no subgoal" in r["message"] for r in faults), (
        faults
    )  # the remote's or the skill's deadline
    assert len([r for r in records if r["kind"] == "subgoal"]) == 1
    # While the second subgoal was awaited the vehicle held: every setpoint from the last
    # servo step to the fault asks for zero velocity, and what was sent is the governor's
    # deceleration ramp: slew-limited steps that never speed up, ending at zero before the
    # fault. (Judged by the ramp itself, not a fixed time: how fast the last servo steps
    # were, and so how long the ramp lasts, depends on the machine's float results.)
    t_last_servo = max(r["t_s"] for r in records if r["kind"] == "servo")
    t_fault = min(r["t_s"] for r in faults if "foresight" in r["message"])
    waiting = [r for r in records if r["kind"] == "setpoint" and t_last_servo < r["t_s"] <= t_fault]
    assert len(waiting) > 10, "setpoints must keep streaming while the foresight is awaited"
    trace = [(r["t_s"], _speed(r["sent"]), r["reasons"]) for r in waiting]
    for r in waiting:
        assert _is_zero(r["requested"]), r
        assert _is_zero(r["sent"]) or "slew" in r["reasons"], trace
    speeds = [speed for _, speed, _ in trace]
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(speeds)), trace
    assert speeds[-1] == 0.0, trace
    # The lockstep sim ran no faster than the wall while the subgoal was awaited: the
    # remote's 4 s (wall) request timeout came after about 4 s of sim time. (Acknowledging
    # each frame at once ran it 8x: the skill's 20 s sim deadline came first, 2.4 s in.)
    assert t_fault - t_last_servo < 8.0, (t_last_servo, t_fault)
    _landed_safely(summary)
