"""The n ablation (evaluation/ablation.py, the paper's Fig. 3b): tiny ip2p models trained
by the real trainer on real door datasets with n = 3 and n = 5 frames record their n;
``i2s-flight eval door`` with both adds the ablation table and plots/ablation_n.png; the
rows pool, count and average the episodes; a model without n gives a clear message.

The episodes of the real CLI run are killed at a 1 s wall limit (a full ip2p flight
takes minutes), so their records are real timeouts. The arithmetic is checked on
records with successes, written and read back through the real episode writer.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch")
pytest.importorskip("diffusers")
pytest.importorskip("pybullet")
pytest.importorskip("matplotlib")

from evaluation.ablation import (  # noqa: E402
    AblationError,
    frames_by_method,
    model_frames,
    n_ablation,
)
from evaluation.episodes import EpisodeRecord, read_record, record_path, write_record  # noqa: E402
from evaluation.report import write_results  # noqa: E402
from evaluation.results_doc import write_results_doc  # noqa: E402
from evaluation.stats import wilson_interval  # noqa: E402
from i2s_flight.datasets import DatasetWriter, DoorDataset, write_episode  # noqa: E402
from i2s_flight.foresight.models import MANIFEST  # noqa: E402
from i2s_flight.foresight.train import TrainConfig, train_foresight  # noqa: E402
from sitl.dataset_door import DoorDatasetConfig, generate_door_dataset  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore:__array__ implementation:DeprecationWarning")
CLI = [sys.executable, "-c", "from i2s_flight.app.cli import main; main()"]
SEEDS = [1000000, 1000001, 1000002]


@pytest.fixture(scope="module")
def models(tmp_path_factory: pytest.TempPathFactory) -> dict[int, Path]:
    """n -> the model folder of a tiny model trained one VAE step and one UNet step on a
    2-episode door dataset of n frames (what matters here is the metadata it records)."""
    import torch

    torch.set_num_threads(1)
    root = tmp_path_factory.mktemp("ablation")
    five = DoorDatasetConfig(episodes=2, frames=5, size=64, seed=0)
    generate_door_dataset(root / "door5", five, progress=False)
    _every_other_frame(root / "door5", root / "door3")
    out = {}
    for n in (3, 5):
        data = root / f"door{n}"
        run = root / f"door{n}-run"
        train = TrainConfig(
            data=data, out=run, config="tiny", image_size=64, steps=1, vae_steps=1,
            batch_size=2, grad_accum=1, warmup_steps=0, checkpoint_every=0,
            validate_every=0, progress=False,
        )  # fmt: skip
        out[n] = train_foresight(train).model_dir
    return out


def _every_other_frame(src: Path, dst: Path) -> None:
    """Frames 0, 2, 4 of the 5-frame set: the poses (evenly spaced in arc length on a path
    that does not depend on n) and so the images of ``--frames 3``, with its manifest."""
    ds = DoorDataset(src)
    m = DoorDatasetConfig(episodes=ds.manifest.episodes, frames=3, size=64, seed=0).manifest()
    with DatasetWriter(dst, m) as writer:
        for e in range(m.episodes):
            write_episode(dst, m, e, {"front": ds.frames(e)[::2]})
        writer.finish()


def _spec(model: Path) -> str:
    return f"ip2p:{model}"


def test_trained_models_record_their_n(models: dict[int, Path]) -> None:
    for n, model in models.items():
        training = json.loads((model / MANIFEST).read_text())["extra"]["training"]
        assert training["frames_per_episode"] == n
        assert len(training["data_fingerprint"]) == 16
        assert model_frames(model) == n
    specs = {"oracle": "oracle", "a": _spec(models[3]), "b": _spec(models[5]) + " (steps=20)"}
    assert frames_by_method(specs) == {"a": 3, "b": 5}
    assert frames_by_method({"a": _spec(models[3])}) == {}  # one learned method: no ablation


def test_eval_door_with_two_n_writes_the_ablation(models: dict[int, Path], tmp_path: Path) -> None:
    out = tmp_path / "eval"
    methods = f"{_spec(models[3])},{_spec(models[5])}"
    args = ["--seeds", "1000000", "--methods", methods, "--size", "64", "--out", str(out)]
    args += ["--method-option", "ip2p.steps=2", "--episode-timeout-s", "1", "--jobs", "2"]
    env = {**os.environ, "I2S_SITL_INSTANCES": "185-189"}
    r = subprocess.run(
        [*CLI, "eval", "door", *args], capture_output=True, text=True, timeout=120, env=env
    )
    assert r.returncode == 0, r.stdout + r.stderr
    table = (out / "table.md").read_text()
    assert "Ablation over n" in table
    assert f"| 3 | {_spec(models[3])} (steps=2) | 0/1 (0%) | 0.00-0.79 | - | - |" in table
    assert f"| 5 | {_spec(models[5])} (steps=2) | 0/1 (0%) |" in table
    abl = json.loads((out / "results.json").read_text())["ablation_n"]
    assert [(row["n"], row["episodes"], row["crashed"]) for row in abl["rows"]] == [
        (3, 1, 1),
        (5, 1, 1),
    ]
    assert (out / "plots" / "ablation_n.png").stat().st_size > 5000
    # docs/results.md picks up the table and the plot.
    page = tmp_path / "docs" / "results.md"
    write_results_doc([out], page)
    text = page.read_text()
    assert "Ablation over n" in text and "(results/eval/ablation_n.png)" in text


def _records(out: Path, keys: dict[str, str]) -> list[EpisodeRecord]:
    """Episodes written and read back through the episode writer. Per seed 1000000..2:
    n=3 model "a": crossed at 60 s, collision, failed; "a2" (another n=3 model):
    crossed at 70 s, crossed at 80 s, timeout; n=5 "b": crossed 50 s, 40 s, 45 s;
    oracle: all crossed."""
    plan = {
        "a": [("crossed", 60.0, 6), ("collision", None, 4), ("failed", None, 12)],
        "a2": [("crossed", 70.0, 7), ("crossed", 80.0, 9), ("timeout", None, None)],
        "b": [("crossed", 50.0, 5), ("crossed", 40.0, 4), ("crossed", 45.0, 6)],
        "oracle": [("crossed", 55.0, 5)] * 3,
    }
    recs = []
    for key in keys:
        for seed, (outcome, t, subgoals) in zip(SEEDS, plan[key], strict=True):
            ok = outcome == "crossed"
            rec = EpisodeRecord(key, seed, ok, outcome, 0 if ok else 1, t, subgoals)
            write_record(out, rec)
            back = read_record(record_path(out, key, seed))
            assert back is not None
            recs.append(back)
    return recs


def test_rows_pool_models_of_the_same_n(models: dict[int, Path], tmp_path: Path) -> None:
    twin = tmp_path / "door3-twin" / "model"  # a second model trained with n = 3
    shutil.copytree(models[3], twin)
    specs = {
        "oracle": "oracle",
        "a": _spec(models[3]),
        "a2": _spec(twin),
        "b": _spec(models[5]),
    }
    out = tmp_path / "results"
    recs = _records(out, specs)
    abl = n_ablation(recs, specs, frames_by_method(specs))
    assert abl is not None
    (n3, n5) = abl.rows
    assert (n3.n, n3.methods, n5.n, n5.methods) == (3, (specs["a"], specs["a2"]), 5, (specs["b"],))
    assert (n3.row.episodes, n3.row.successes, n5.row.successes) == (6, 3, 3)
    assert (n3.row.ci_low, n3.row.ci_high) == wilson_interval(3, 6)
    assert n3.row.mean_time_to_cross_s == pytest.approx((60 + 70 + 80) / 3)  # successes only
    assert n3.row.mean_subgoals == pytest.approx((6 + 4 + 12 + 7 + 9) / 5)
    assert n5.row.mean_time_to_cross_s == pytest.approx(45.0)
    assert [r.spec for r in abl.references] == ["oracle"]
    write_results(out, recs, specs, SEEDS)
    table = (out / "table.md").read_text()
    assert f"| 3 | {specs['a']}; {specs['a2']} | 3/6 (50%) | 0.19-0.81 | 70.0 | 7.6 |" in table
    assert f"| 5 | {specs['b']} | 3/3 (100%) | 0.44-1.00 | 45.0 | 5.0 |" in table
    assert "| - | oracle (reference) | 3/3 (100%) |" in table
    assert (out / "plots" / "ablation_n.png").is_file()
    # All learned models with one n: no ablation.
    same = {k: specs[k] for k in ("oracle", "a", "a2")}
    assert n_ablation(recs, same, frames_by_method(same)) is None


def _without_n(model: Path, dst: Path, data: str | None) -> Path:
    shutil.copytree(model, dst)
    manifest = json.loads((dst / MANIFEST).read_text())
    del manifest["extra"]["training"]["frames_per_episode"]
    manifest["extra"]["training"]["data"] = data
    (dst / MANIFEST).write_text(json.dumps(manifest))
    return dst


def test_a_model_without_n_gives_a_clear_message(models: dict[int, Path], tmp_path: Path) -> None:
    # 1. A model from before the field: its n from the dataset it records, if still there.
    recorded = json.loads((models[5] / MANIFEST).read_text())["extra"]["training"]["data"]
    old = _without_n(models[5], tmp_path / "old" / "model", recorded)
    assert model_frames(old) == 5
    # 2. Neither the field nor the dataset: the message names the folder and the fix.
    bare = _without_n(models[5], tmp_path / "bare" / "model", str(tmp_path / "gone"))
    with pytest.raises(AblationError, match=r"records no training frames per sequence") as e:
        model_frames(bare)
    assert str(bare) in str(e.value) and "train-foresight" in str(e.value)
    # 3. In a report, a note instead of the ablation; the rest of the report is written.
    specs = {"a": _spec(models[3]), "b": _spec(bare)}
    out = tmp_path / "results"
    out.mkdir()
    recs = [EpisodeRecord(k, SEEDS[0], False, "failed", 1) for k in specs]
    write_results(out, recs, specs, SEEDS[:1])
    table = (out / "table.md").read_text()
    assert "The n ablation was not made: n ablation: model" in table
    assert f"| {specs['b']} | 0/1 (0%) |" in table
    assert not (out / "plots" / "ablation_n.png").exists()
    assert "ablation_n" not in json.loads((out / "results.json").read_text())
