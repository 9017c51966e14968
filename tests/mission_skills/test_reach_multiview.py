"""A tiny multi-view foresight (wrist + overhead) trains on a generated reach dataset and
drives a reach episode end to end: ``i2s-flight mission`` starts its own simulated agent,
the skill imagines from the wrist frame with the overhead frame as the auxiliary view,
servoes, and the mission ends (a tiny model need not reach). Agent ports 18090-18099.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

pytest.importorskip("diffusers")

from i2s_flight.foresight.models import read_manifest  # noqa: E402
from i2s_flight.foresight.train import TrainConfig, train_foresight  # noqa: E402
from manipulation.dataset_reach import ReachDatasetConfig, generate_reach_dataset  # noqa: E402
from mission_skills.schema import MISSIONS_DIR  # noqa: E402

CLI = "from i2s_flight.app.cli import main; main()"


def _mission(tmp: Path, model_dir: Path) -> Path:
    data = yaml.safe_load((MISSIONS_DIR / "reach_red_cube.yaml").read_text())
    data["foresight"] = {"backend": "ip2p", "options": {"model_dir": str(model_dir), "steps": 2}}
    data["camera"]["overhead"] = True  # the model's auxiliary view
    step = data["steps"][0]
    step.update(subgoal_budget=2, servo_max_steps=5, timeout_s=60)
    path = tmp / "reach_multiview.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


@pytest.mark.timeout(600)
def test_a_tiny_multiview_model_trains_on_reach_demos_and_drives_a_reach(tmp_path: Path) -> None:
    data = tmp_path / "reach"
    generate_reach_dataset(
        data, ReachDatasetConfig(task="red_cube", episodes=2, frames=3, size=32), progress=False
    )
    manifest = json.loads((data / "manifest.json").read_text())
    assert manifest["views"] == ["wrist", "overhead"]
    report = train_foresight(
        TrainConfig(
            data=data,
            out=tmp_path / "run",
            config="tiny",
            image_size=32,
            steps=20,
            vae_steps=5,
            batch_size=2,
            grad_accum=1,
            lr=1e-3,
            warmup_steps=0,
            checkpoint_every=0,
            validate_every=0,
            progress=False,
        )  # fmt: skip
    )
    info = read_manifest(report.model_dir)
    assert info.n_aux_views == 1  # the UNet takes 8 + 4 x 1 input channels
    unet_cfg = json.loads((report.model_dir / "unet" / "config.json").read_text())
    assert unet_cfg["in_channels"] == 12
    losses = report.losses("unet")
    assert len(losses) == 20 and all(x == x for x in losses)  # finite

    mission = _mission(tmp_path, report.model_dir)
    env = {**os.environ, "I2S_AGENT_PORTS": "18090-18099"}
    cmd = [sys.executable, "-c", CLI, "mission", str(mission), "--seed", "3"]
    cmd += ["--out", str(tmp_path / "runs"), "--no-live", "--no-plots"]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=400)
    assert r.returncode in (0, 1), r.stdout[-1500:] + r.stderr[-3000:]
    (run,) = sorted((tmp_path / "runs").iterdir())
    records = [json.loads(line) for line in (run / "flight.jsonl").read_text().splitlines()]
    subgoals = [x for x in records if x["kind"] == "subgoal"]
    assert subgoals and all(x["source"] == "ip2p" for x in subgoals)
    assert all(x["info"]["n_aux_views"] == 1 for x in subgoals)  # the overhead view went in
    assert len(subgoals) <= 2  # the subgoal budget
    assert any(x["kind"] == "servo" for x in records)
    summary = json.loads((run / "summary.json").read_text())
    assert summary["exit_code"] == r.returncode
