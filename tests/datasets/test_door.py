"""``i2s-flight dataset door``: real PyBullet renders of the door world, through the real
CLI (typer's CliRunner, in this process) and the generator function. Tiny datasets
(3 episodes x 4 frames at 64x64) keep it to a few seconds."""

from __future__ import annotations

import csv
import importlib.util
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from i2s_flight.app.cli import app
from i2s_flight.datasets import EVAL_SEED_START, DatasetError, DoorDataset, validate
from sitl import dataset_door
from sitl.dataset_door import DoorDatasetConfig, generate_door_dataset

pytest.importorskip("pybullet")

CONFIG = DoorDatasetConfig(episodes=3, frames=4, size=64, seed=0)


def _tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name != ".lock"
    }


@pytest.fixture(scope="module")
def base(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """3 x 4 at 64 px, made by the CLI; tests copy it before changing anything."""
    out = tmp_path_factory.mktemp("door") / "ds"
    args = ["dataset", "door", "--episodes", "3", "--frames", "4", "--size", "64"]
    result = CliRunner().invoke(app, [*args, "--seed", "0", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "3 episodes rendered, 0 already there" in result.output
    return out


@pytest.fixture
def copy(base: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "ds"
    shutil.copytree(base, dst)
    return dst


def test_manifest_and_samples_table(base: Path) -> None:
    m = validate(base, checksums=True)
    assert (m.kind, m.episodes, m.frames_per_episode, m.width, m.height) == ("door", 3, 4, 64, 64)
    assert m.prompts == ("cross the door",) and m.views == ("front",) and m.split == "train"
    assert list(m.seeds) == [0, 1, 2]
    if importlib.util.find_spec("pandas") is not None:
        import pandas as pd

        df = pd.read_csv(base / "samples.csv")
        rows = df.astype(str).to_dict("records")
    else:
        with open(base / "samples.csv", newline="") as f:
            rows = list(csv.DictReader(f))
    assert len(rows) == 3 * 3
    assert {r["prompt"] for r in rows} == {"cross the door"}
    assert [(r["episode"], r["index"]) for r in rows[:4]] == [
        ("0", "0"), ("0", "1"), ("0", "2"), ("1", "0")
    ]  # fmt: skip
    assert all((base / r["input"]).is_file() and (base / r["target"]).is_file() for r in rows)


def test_reader_pairs_chain_and_the_path_crosses_the_door(base: Path) -> None:
    ds = DoorDataset(base)
    assert len(ds) == 9
    samples = list(ds)
    for a, b in zip(samples, samples[1:], strict=False):
        if a.episode == b.episode:
            assert b.index == a.index + 1
            assert np.array_equal(b.input_rgb, a.target_rgb)
    for s in samples:
        assert s.input_rgb.shape == (64, 64, 3) and s.input_rgb.dtype == np.uint8
        assert not np.array_equal(s.input_rgb, s.target_rgb)  # the camera moved
    assert DoorDataset(base, size=32)[0].target_rgb.shape == (32, 32, 3)
    # Episodes differ (their own world and start), and each path ends past the wall.
    assert not np.array_equal(ds.frames(0)[0], ds.frames(1)[0])
    for e in range(3):
        rec = ds.episode_info(e)
        info, door = rec["info"], rec["info"]["world"]["door"]
        assert rec["seed"] == e and len(info["T_ned_cam"]) == 4
        x = [T[0][3] for T in info["T_ned_cam"]]
        assert all(b > a for a, b in zip(x, x[1:], strict=False))  # always forward (north)
        far_face = door["center_ned_m"][0] + door["wall_thickness_m"] / 2.0
        assert x[-1] == pytest.approx(far_face + CONFIG.past_wall_m, abs=1e-6)
        assert x[0] < door["center_ned_m"][0] - CONFIG.distance_m[0] + 1e-6
        # The end is level with the opening's centre line, inside it.
        y_end, z_end = info["T_ned_cam"][-1][1][3], info["T_ned_cam"][-1][2][3]
        assert abs(y_end - door["center_ned_m"][1]) < 1e-6
        assert -door["height_m"] < z_end < 0.0


def test_same_seed_same_bytes(base: Path, tmp_path: Path) -> None:
    report = generate_door_dataset(tmp_path / "again", CONFIG, progress=False)
    assert report.complete and report.generated == (0, 1, 2)
    assert _tree(tmp_path / "again") == _tree(base)


def test_worker_processes_write_the_same_bytes(
    base: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Two workers, each replaced after one episode: two pools in turn (2 + 1 episodes).
    monkeypatch.setattr(dataset_door, "EPISODES_PER_WORKER", 1)
    report = generate_door_dataset(tmp_path / "par", CONFIG, jobs=2, progress=False)
    assert report.complete and report.generated == (0, 1, 2)
    assert _tree(tmp_path / "par") == _tree(base)


def test_interrupted_run_resumes_without_redoing(copy: Path, base: Path) -> None:
    # Simulate an interrupt: episode 1 never got renamed into place, its partial folder
    # is still there, and the run never finished (no samples.csv, complete false).
    shutil.rmtree(copy / "episodes" / "000001")
    partial = copy / "episodes" / ".partial-000001-31337"
    partial.mkdir()
    (partial / "front_00.png").write_bytes(b"\x89PNG half")
    (copy / "samples.csv").unlink()
    manifest = json.loads((copy / "manifest.json").read_text())
    manifest["complete"] = False
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(DatasetError, match="complete is false"):
        DoorDataset(copy)
    kept = {p: p.stat().st_mtime_ns for p in (copy / "episodes").glob("00000[02]/*")}

    report = generate_door_dataset(copy, CONFIG, progress=False)

    assert report.generated == (1,) and report.skipped == (0, 2) and report.complete
    assert {p: p.stat().st_mtime_ns for p in kept} == kept  # untouched
    assert not partial.exists()
    assert _tree(copy) == _tree(base)
    # A run on a complete folder renders nothing.
    assert generate_door_dataset(copy, CONFIG, progress=False).generated == ()


def test_chunked_run_and_two_frames_give_one_pair(tmp_path: Path) -> None:
    config = DoorDatasetConfig(episodes=2, frames=2, size=32, seed=5)
    first = generate_door_dataset(tmp_path / "n2", config, progress=False, stop_after=1)
    assert first.generated == (0,) and not first.complete
    with pytest.raises(DatasetError, match="complete is false"):
        validate(tmp_path / "n2")
    second = generate_door_dataset(tmp_path / "n2", config, progress=False)
    assert second.generated == (1,) and second.skipped == (0,) and second.complete
    ds = DoorDataset(tmp_path / "n2")
    assert [(s.episode, s.index, s.seed) for s in ds] == [(0, 0, 5), (1, 0, 6)]
    assert ds.manifest.pairs_per_episode == 1


def test_other_arguments_are_refused(copy: Path) -> None:
    result = CliRunner().invoke(
        app, ["dataset", "door", "--episodes", "3", "--frames", "9", "--size", "64",
              "--out", str(copy)],
    )  # fmt: skip
    assert result.exit_code == 2
    assert "manifest.json: frames_per_episode: 4 here, 9 asked" in result.output
    with pytest.raises(DatasetError, match=r"width: 64 here, 128 asked"):
        generate_door_dataset(
            copy, DoorDatasetConfig(episodes=3, frames=4, size=128), progress=False
        )
    assert validate(copy).frames_per_episode == 4  # nothing was changed


def test_damaged_folder_is_detected_and_named(copy: Path) -> None:
    png = copy / "episodes" / "000002" / "front_03.png"
    png.write_bytes(png.read_bytes()[:100])
    result = CliRunner().invoke(app, ["dataset", "check", str(copy)])
    assert result.exit_code == 1
    assert "000002/front_03.png: 100 bytes, episode.json says" in result.output
    # Resuming does not paper over it either.
    with pytest.raises(DatasetError, match="000002: delete this folder to regenerate"):
        generate_door_dataset(copy, CONFIG, progress=False)
    (copy / "episodes" / "000000" / "front_01.png").unlink()
    with pytest.raises(DatasetError, match=r"000000/front_01\.png: missing"):
        DoorDataset(copy)


def test_seed_ranges() -> None:
    assert DoorDatasetConfig(split="eval").seed_start == EVAL_SEED_START
    assert DoorDatasetConfig().manifest().split == "train"
    with pytest.raises(ValueError, match="held-out range"):
        DoorDatasetConfig(episodes=2, seed=EVAL_SEED_START - 1)
    with pytest.raises(ValueError, match="evaluation seeds must be"):
        DoorDatasetConfig(split="eval", seed=3)
    result = CliRunner().invoke(
        app, ["dataset", "door", "--seed", str(EVAL_SEED_START), "--out", "/nonexistent/x"]
    )
    assert result.exit_code == 2 and "held-out range" in result.output
