"""The ``pose_diffusion`` skill: the mission step it reads (and what the evaluation runner
writes for ``pose-diffusion:DIR``), and a door mission flown with it in the embedded SITL
(its own process, lockstep, real MAVLink and Zenoh): a policy that always says "arrived"
and a tiny policy trained here on a generated door dataset, one step each, then land.

SITL instances 195-199 ($I2S_SITL_INSTANCES).
"""

from __future__ import annotations

import json
import math
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml

torch = pytest.importorskip("torch")
pytest.importorskip("diffusers")
pytest.importorskip("pybullet")

from evaluation.door import method_mission  # noqa: E402
from evaluation.methods import parse_methods  # noqa: E402
from i2s_flight.app.flier import FlyOptions  # noqa: E402
from i2s_flight.app.flightlog import read_log  # noqa: E402
from i2s_flight.app.fly import fly  # noqa: E402
from i2s_flight.policy.pose_diffusion import (  # noqa: E402
    POLICY_PRESETS,
    PolicyConfig,
    PoseDiffusionPolicy,
)
from i2s_flight.policy.train import PolicyTrainConfig, train_policy  # noqa: E402
from mission_skills.schema import (  # noqa: E402
    MISSIONS_DIR,
    MissionError,
    PoseDiffusion,
    load_mission,
    parse_mission,
)
from sitl.dataset_door import DoorDatasetConfig, generate_door_dataset  # noqa: E402

torch.set_num_threads(1)
SIZE = 64
TRAINED_STEPS = 30


@pytest.fixture(scope="module")
def trained_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("pd_skill")
    generate_door_dataset(
        root / "door", DoorDatasetConfig(episodes=4, frames=3, size=SIZE, seed=0), progress=False
    )
    cfg = PolicyTrainConfig(
        data=root / "door", out=root / "run", steps=200, model="tiny", batch_size=12, lr=1e-3,
        warmup_steps=20, progress=False,
    )  # fmt: skip
    return train_policy(cfg).model_dir


@pytest.fixture(scope="module")
def arrived_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A policy whose action range is zero: every sample is (almost exactly) no motion."""
    cfg = PolicyConfig(action_low=(0.0,) * 4, action_high=(0.0,) * 4, **POLICY_PRESETS["tiny"])
    return PoseDiffusionPolicy(cfg).save(tmp_path_factory.mktemp("pd_zero") / "model")


def _door_mission(tmp: Path, steps: list[dict[str, Any]]) -> Path:
    """The shipped door mission at 64 px with ``steps`` in place of imagine_servo, a short
    hold and a 0.3 m forward leg (the policies may stop anywhere before the wall)."""
    data = yaml.safe_load((MISSIONS_DIR / "door_cross.yaml").read_text())
    data["camera"]["width"] = data["camera"]["height"] = SIZE
    data.pop("foresight")  # the policies need none
    out: list[dict[str, Any]] = []
    for step in data["steps"]:
        if step["skill"] == "imagine_servo":
            out += steps
            continue
        if step["skill"] == "align":  # takes the foresight's last steps; there is none
            continue
        if step["skill"] == "hold":
            step["duration_s"] = 0.5
        elif step["skill"] == "forward":
            step["distance_m"] = 0.3
        out.append(step)
    data["steps"] = out
    path = tmp / "door_pose_diffusion.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


# ---------------------------------------------------------------------------- the step


def test_the_evaluation_runners_mission_validates(arrived_dir: Path) -> None:
    (method,) = parse_methods(f"pose-diffusion:{arrived_dir}")
    base = yaml.safe_load((MISSIONS_DIR / "door_cross.yaml").read_text())
    mission = parse_mission(yaml.safe_dump(method_mission(base, method, SIZE)))
    step = mission.steps[2]
    assert isinstance(step, PoseDiffusion) and step.model_dir == str(arrived_dir)
    assert (step.max_steps, step.sample_steps, step.stop_translation_m) == (900, 10, 0.1)


def test_a_missing_model_folder_is_refused_before_flight(tmp_path: Path) -> None:
    path = tmp_path / "m.yaml"
    path.write_text(
        textwrap.dedent(
            f"""\
            name: pd
            steps:
              - skill: takeoff
              - skill: pose_diffusion
                model_dir: {tmp_path / "nothing"}
                sample_steps: 0
              - skill: land
            """
        )
    )
    with pytest.raises(MissionError) as err:
        load_mission(path)
    issues = list(err.value.issues)
    assert any(
        "m.yaml:5: steps[1].pose_diffusion.model_dir: no pose-diffusion model folder" in i
        for i in issues
    ), issues
    assert any("m.yaml:6: steps[1].pose_diffusion.sample_steps: must be > 0" in i for i in issues)


# ---------------------------------------------------------------------------- the flight


@pytest.mark.timeout(300)
def test_door_mission_flies_the_policies_and_lands(
    tmp_path: Path, trained_dir: Path, arrived_dir: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("I2S_SITL_INSTANCES", "195-199")
    mission = _door_mission(
        tmp_path,
        [
            {"skill": "pose_diffusion", "model_dir": str(arrived_dir), "sample_steps": 2},
            {"skill": "pose_diffusion", "model_dir": str(trained_dir), "max_steps": TRAINED_STEPS},
        ],
    )
    code = fly(
        FlyOptions(
            path=mission, out=tmp_path / "runs", live=False, plots=False, seed=3, world="door-easy"
        )
    )
    (run,) = sorted((tmp_path / "runs").iterdir())
    summary = json.loads((run / "summary.json").read_text())
    assert summary["exit_code"] == code
    report = summary["report"]
    steps = report["steps"]
    print(f"\noutcome {summary['sitl']['outcome']}; steps:")
    for s in steps:
        print(f"  {s['skill']}: ok={s['ok']} {s['detail']} ({s['t_end_s'] - s['t_start_s']:.1f} s)")
    skills = [s["skill"] for s in steps]
    assert skills == ["takeoff", "hold", "pose_diffusion", "pose_diffusion", "forward", "land"]
    zero, policy = steps[2], steps[3]
    assert zero["ok"] and zero["detail"].startswith("arrived: 3 actions below 0.1 m at step 3")
    assert policy["ok"] and policy["detail"] == f"max_steps {TRAINED_STEPS} spent", policy
    assert steps[-1]["ok"] and summary["sitl"]["outcome"] not in ("collision", "out_of_bounds")

    servo = [r for r in read_log(run / "flight.jsonl") if r["kind"] == "servo"]
    assert len(servo) == 3 + TRAINED_STEPS
    assert all(r["frame"] == "body_frd" for r in servo)  # the multirotor's 4 DoF
    for first in (servo[0], servo[3]):  # each step's first PE has no previous frame
        assert math.isnan(float(first["photometric_error"]))  # logged as "nan"
    assert all(np.isfinite(float(r["photometric_error"])) for r in servo[4:])
    flown = servo[3:]
    v = np.array([r["v_m_s"] for r in flown])
    # The cap is the camera's 0.5 m/s; the body, 0.1 m behind the camera, adds at most
    # 0.1 m x the capped 0.8 rad/s turn rate.
    assert np.all(np.isfinite(v)) and np.all(np.linalg.norm(v, axis=1) <= 0.5 + 0.1 * 0.8)
    # The trained policy learned to fly ahead (its demonstrations: ~1.6 m per step).
    assert np.mean(v[:, 0]) > 0.2, v
    assert all(r["action_translation_m"] < 0.01 for r in servo[:3])
