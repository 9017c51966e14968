"""``i2s-flight dataset reach``: real renders of the simulated xArm through the real CLI
(typer's CliRunner) and the generator. Tiny datasets (2 episodes x 3 frames, 64 px)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from i2s_flight.app.cli import app
from i2s_flight.datasets import EVAL_SEED_START, ForesightDataset, validate
from manipulation.dataset_reach import ReachDatasetConfig, generate_reach_dataset

pytest.importorskip("pybullet")

ARGS = ["dataset", "reach", "--episodes", "2", "--frames", "3", "--size", "64"]


def _tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name != ".lock"
    }


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("reach") / "ds"
    result = CliRunner().invoke(app, [*ARGS, "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "2 episodes rendered, 0 already there" in result.output
    return out


def test_writes_checks_and_reads_back_both_views(base: Path) -> None:
    result = CliRunner().invoke(app, ["dataset", "check", str(base), "--checksums"])
    assert result.exit_code == 0, result.output
    m = validate(base, checksums=True)
    assert (m.kind, m.episodes, m.frames_per_episode, m.width) == ("reach", 2, 3, 64)
    assert m.views == ("wrist", "overhead") and m.split == "train"
    assert m.prompts == (
        "reach the charger socket",
        "reach the red cube",
        "reach the round hole of the shape sorter",
        "reach the top block of the stack",
        "reach the window handle",
    )
    ds = ForesightDataset(base)
    assert len(ds) == 2 * 2 and ds.aux_views == ("overhead",)
    s = ds[1]
    assert (s.episode, s.index, s.prompt) == (0, 1, "reach the charger socket")
    assert ds[2].prompt == "reach the red cube"  # "all": the tasks in turn
    assert s.input_rgb.shape == (64, 64, 3) and s.aux_input_rgb["overhead"].shape == (64, 64, 3)
    # The wrist view moves along the path; the overhead view is fixed per episode.
    wrist = ds.frames(0)
    assert not np.array_equal(wrist[0], wrist[1]) and not np.array_equal(wrist[1], wrist[2])
    over = ds.frames(0, "overhead")
    assert np.array_equal(over[0], over[2])
    info = ds.episode_info(0)["info"]
    assert info["task"] == "charger" and len(info["T_base_cam"]) == 3
    goal = np.array(info["world"]["T_base_cam_goal"]).reshape(4, 4)
    np.testing.assert_allclose(np.array(info["T_base_cam"][-1]), goal, atol=1e-12)


def test_mismatched_rerun_is_refused_and_same_args_resume(base: Path, tmp_path: Path) -> None:
    result = CliRunner().invoke(app, [*ARGS[:-2], "--size", "96", "--out", str(base)])
    assert result.exit_code == 2
    assert (
        "made with other arguments" in result.output and "width: 64 here, 96 asked" in result.output
    )
    result = CliRunner().invoke(app, [*ARGS, "--out", str(base)])
    assert result.exit_code == 0 and "0 episodes rendered, 2 already there" in result.output
    # Interrupted after one episode, then resumed: the same bytes as one go.
    out = tmp_path / "ds"
    config = ReachDatasetConfig(episodes=2, frames=3, size=64)
    first = generate_reach_dataset(out, config, progress=False, stop_after=1)
    assert not first.complete and first.generated == (0,)
    rest = generate_reach_dataset(out, config, progress=False)
    assert rest.complete and rest.generated == (1,) and rest.skipped == (0,)
    assert _tree(out) == _tree(base)


def test_one_task_and_the_held_out_split(tmp_path: Path) -> None:
    config = ReachDatasetConfig(task="window", episodes=1, frames=2, size=32, split="eval")
    report = generate_reach_dataset(tmp_path / "ev", config, progress=False)
    m = report.manifest
    assert m.complete and m.split == "eval" and list(m.seeds) == [EVAL_SEED_START]
    assert m.prompts == ("reach the window handle",)
    rec = json.loads((tmp_path / "ev/episodes/000000/episode.json").read_text())
    assert rec["seed"] == EVAL_SEED_START and rec["info"]["world"]["task"] == "window"
    with pytest.raises(ValueError, match="'door' is not a task; known: charger"):
        ReachDatasetConfig(task="door")
    with pytest.raises(ValueError, match="held-out range"):
        ReachDatasetConfig(episodes=2, seed=EVAL_SEED_START - 1)
