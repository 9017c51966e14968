"""The dataset format on its own: writer, validator and reader on synthetic images, with a
main view and auxiliary views (the layout the manipulation datasets will use)."""

from __future__ import annotations

import csv
import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from i2s_flight.datasets import (
    EVAL_SEED_START,
    DatasetError,
    DatasetWriter,
    DoorDataset,
    ForesightDataset,
    Manifest,
    read_manifest,
    validate,
    write_episode,
)
from i2s_flight.datasets.format import encode_png, png_size, read_png, sample_columns

W, H = 24, 16


def _manifest(**kw: object) -> Manifest:
    args: dict[str, object] = dict(
        kind="reach",
        prompts=("reach the red cube", "reach the blue cube"),
        frames_per_episode=3,
        episodes=2,
        seed_start=10,
        width=W,
        height=H,
        views=("wrist", "overhead"),
        generator="tests.synthetic",
        generator_args={"arm": "xarm6", "speed": 0.5},
    )
    args.update(kw)
    return Manifest(**args)  # type: ignore[arg-type]


def _images(m: Manifest, episode: int) -> dict[str, list[np.ndarray]]:
    """Distinct images: view v, frame k of episode e is filled with a known pattern."""
    out = {}
    for v, view in enumerate(m.views):
        frames = []
        for k in range(m.frames_per_episode):
            rng = np.random.default_rng([episode, v, k])
            frames.append(rng.integers(0, 256, size=(m.height, m.width, 3), dtype=np.uint8))
        out[view] = frames
    return out


def _write(root: Path, m: Manifest) -> Manifest:
    with DatasetWriter(root, m) as w:
        for e in range(m.episodes):
            write_episode(root, m, e, _images(m, e), prompt=m.prompts[e % len(m.prompts)])
        return w.finish()


@pytest.fixture
def dataset(tmp_path: Path) -> tuple[Path, Manifest]:
    m = _manifest()
    return tmp_path / "ds", _write(tmp_path / "ds", m)


def test_png_round_trip_and_header() -> None:
    img = np.random.default_rng(0).integers(0, 256, size=(H, W, 3), dtype=np.uint8)
    blob = encode_png(img)
    assert blob == encode_png(img.copy())  # deterministic bytes
    with pytest.raises(ValueError, match="HxWx3 uint8"):
        encode_png(img.astype(np.float32))


def test_reader_yields_pairs_with_aux_views(dataset: tuple[Path, Manifest]) -> None:
    root, m = dataset
    assert m.complete and validate(root, checksums=True) == m
    ds = ForesightDataset(root)
    assert len(ds) == m.episodes * (m.frames_per_episode - 1) == 4
    for s in ds:
        want = _images(m, s.episode)
        assert np.array_equal(s.input_rgb, want["wrist"][s.index])
        assert np.array_equal(s.target_rgb, want["wrist"][s.index + 1])
        assert np.array_equal(s.aux_input_rgb["overhead"], want["overhead"][s.index])
        assert np.array_equal(s.aux_target_rgb["overhead"], want["overhead"][s.index + 1])
        assert s.seed == 10 + s.episode
        assert s.prompt == m.prompts[s.episode % 2]
    assert ds.frames(1, "overhead")[2].shape == (H, W, 3)
    assert ds.episode_info(1)["seed"] == 11
    # Aux views can be left out, images resized.
    small = ForesightDataset(root, size=(12, 8), aux_views=())
    assert small[0].input_rgb.shape == (8, 12, 3) and small[0].aux_input_rgb == {}
    with pytest.raises(ValueError, match="not in"):
        ForesightDataset(root, aux_views=["side"])
    with pytest.raises(DatasetError, match="kind is 'reach', expected 'door'"):
        DoorDataset(root)


def test_samples_csv_columns(dataset: tuple[Path, Manifest]) -> None:
    root, _ = dataset
    with open(root / "samples.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == sample_columns(("wrist", "overhead"))
    assert list(rows[0]) == [
        "episode", "index", "seed", "prompt", "input", "target",
        "input_overhead", "target_overhead",
    ]  # fmt: skip
    assert rows[1]["input"] == "episodes/000000/wrist_01.png"
    assert rows[1]["target_overhead"] == "episodes/000000/overhead_02.png"
    assert (root / rows[3]["target"]).is_file()


def test_manifest_round_trip_and_edit_detected(dataset: tuple[Path, Manifest]) -> None:
    root, m = dataset
    assert read_manifest(root) == m
    data = json.loads((root / "manifest.json").read_text())
    data["frames_per_episode"] = 4
    (root / "manifest.json").write_text(json.dumps(data))
    with pytest.raises(DatasetError, match=r"manifest\.json: fingerprint .* edited"):
        validate(root)


def test_manifest_rules() -> None:
    with pytest.raises(ValueError, match="frames_per_episode"):
        _manifest(frames_per_episode=1)
    with pytest.raises(ValueError, match="repeat"):
        _manifest(views=("wrist", "wrist"))
    with pytest.raises(ValueError, match="reserved"):
        _manifest(views=("input",))
    assert _manifest(seed_start=EVAL_SEED_START).split == "eval"
    mixed = _manifest(seed_start=EVAL_SEED_START - 1)
    assert mixed.split == "mixed"
    with pytest.raises(ValueError, match="straddle"):
        DatasetWriter("/nonexistent/never-created", mixed)


def test_damage_is_named(dataset: tuple[Path, Manifest]) -> None:
    root, m = dataset
    ep = root / "episodes" / "000001"
    # Truncated file: caught by the size check.
    png = ep / "overhead_02.png"
    original = png.read_bytes()
    png.write_bytes(original[:-10])
    with pytest.raises(DatasetError, match=r"overhead_02\.png: \d+ bytes, episode\.json says"):
        validate(root)
    png.write_bytes(original)
    assert validate(root) == m
    # Same size, other bytes: caught only by the checksums.
    blob = bytearray(original)
    blob[-20] ^= 0xFF
    png.write_bytes(bytes(blob))
    validate(root)  # structure is fine
    with pytest.raises(DatasetError, match=r"000001/overhead_02\.png: SHA-256 differs"):
        validate(root, checksums=True)
    with pytest.raises(ValueError, match="overhead_02.png"):
        read_png(png)  # and decoding says which file
    # Missing file, stray file, stray folder: each named.
    (ep / "wrist_00.png").unlink()
    (ep / "notes.txt").write_text("x")
    (root / "episodes" / "000007").mkdir()
    with pytest.raises(DatasetError) as e:
        validate(root)
    text = str(e.value)
    assert "000001/wrist_00.png: missing" in text
    assert "notes.txt: unexpected file" in text
    assert "000007: not an episode of this dataset" in text


def test_episode_from_other_run_is_not_mixed(tmp_path: Path) -> None:
    a = _write(tmp_path / "a", _manifest())
    _write(tmp_path / "b", _manifest(generator_args={"arm": "xarm6", "speed": 0.7}))
    shutil.rmtree(tmp_path / "a" / "episodes" / "000001")
    shutil.copytree(tmp_path / "b" / "episodes" / "000001", tmp_path / "a" / "episodes" / "000001")
    with pytest.raises(DatasetError, match=r"000001/episode\.json: fingerprint .* other arguments"):
        validate(tmp_path / "a")
    # A resume of "a" refuses too, and says what to do.
    with (
        pytest.raises(DatasetError, match="delete this folder to regenerate"),
        DatasetWriter(tmp_path / "a", a) as w,
    ):
        w.done()


def test_writer_refuses_other_args_foreign_folders_and_second_writer(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    m = _manifest()
    w = DatasetWriter(root, m)
    with pytest.raises(DatasetError, match="another generator is writing"):
        DatasetWriter(root, m)
    w.close()
    with pytest.raises(DatasetError, match=r"frames_per_episode: 3 here, 4 asked"):
        DatasetWriter(root, _manifest(frames_per_episode=4))
    with pytest.raises(DatasetError, match=r"generator_args\.speed: 0\.5 here, 0\.6 asked"):
        DatasetWriter(root, _manifest(generator_args={"arm": "xarm6", "speed": 0.6}))
    other = tmp_path / "photos"
    other.mkdir()
    (other / "cat.png").write_bytes(b"")
    with pytest.raises(DatasetError, match="not empty and has no manifest.json"):
        DatasetWriter(other, m)


def test_incomplete_and_partial_folders(tmp_path: Path) -> None:
    root = tmp_path / "ds"
    m = _manifest()
    with DatasetWriter(root, m):
        write_episode(root, m, 0, _images(m, 0))
    partial = root / "episodes" / ".partial-000001-4242"
    partial.mkdir()
    (partial / "wrist_00.png").write_bytes(b"half")
    with pytest.raises(DatasetError) as e:
        ForesightDataset(root)
    assert "complete is false" in str(e.value)
    assert ".partial-000001-4242: partial episode" in str(e.value)
    # Resuming clears the partial folder and keeps episode 0.
    with DatasetWriter(root, m) as w:
        assert not partial.exists()
        assert w.done() == {0}
        with pytest.raises(DatasetError, match="episodes missing: \\[1\\]"):
            w.finish()
        write_episode(root, m, 1, _images(m, 1))
        w.finish()
    assert len(ForesightDataset(root)) == 4
    assert png_size(root / "episodes" / "000001" / "wrist_02.png") == (W, H)


def test_write_episode_checks_its_input(tmp_path: Path) -> None:
    m = _manifest()
    imgs = _images(m, 0)
    with pytest.raises(ValueError, match="views"):
        write_episode(tmp_path, m, 0, {"wrist": imgs["wrist"]})
    with pytest.raises(ValueError, match="has 2 frames, expected 3"):
        write_episode(tmp_path, m, 0, {"wrist": imgs["wrist"][:2], "overhead": imgs["overhead"]})
    with pytest.raises(ValueError, match="prompt"):
        write_episode(tmp_path, m, 0, imgs, prompt="dance")
    with pytest.raises(ValueError, match="outside 0..1"):
        write_episode(tmp_path, m, 2, imgs)


def test_deleted_episode_of_a_complete_folder(dataset: tuple[Path, Manifest]) -> None:
    root, m = dataset
    shutil.rmtree(root / "episodes" / "000001")
    with pytest.raises(DatasetError, match=r"1 episode folder\(s\) missing: .*000001"):
        validate(root)
    with DatasetWriter(root, m) as w:
        assert w.done() == {0}
        assert read_manifest(root).complete is False  # not complete while it is redone
        write_episode(root, m, 1, _images(m, 1), prompt=m.prompts[1])
        assert w.finish().complete
    assert validate(root, checksums=True) == m


def test_reading_needs_no_simulator() -> None:
    code = (
        "import sys, i2s_flight.datasets; "
        "bad = {'pybullet', 'sitl', 'zenoh', 'torch'} & set(sys.modules); "
        "assert not bad, bad"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
