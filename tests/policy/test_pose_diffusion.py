"""The Pose-Diffusion baseline (i2s_flight.policy): actions from camera poses, a tiny
policy trained on a real generated door dataset (4 episodes x 3 frames at 64 px), its
loss, save/load, determinism, and the errors for bad images and bad model folders."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("diffusers")
pytest.importorskip("pybullet")

from typer.testing import CliRunner  # noqa: E402

from i2s_flight.app.cli import app  # noqa: E402
from i2s_flight.policy.actions import camera_twist_from_action, episode_actions  # noqa: E402
from i2s_flight.policy.pose_diffusion import (  # noqa: E402
    CONFIG_JSON,
    POLICY_PRESETS,
    WEIGHTS,
    PolicyConfig,
    PolicyFolderError,
    PoseDiffusionPolicy,
)
from i2s_flight.policy.train import (  # noqa: E402
    LOSS_JSONL,
    PolicyTrainConfig,
    PolicyTrainReport,
    TrainError,
    load_demonstrations,
    read_loss_log,
    train_policy,
)
from sitl.dataset_door import DoorDatasetConfig, generate_door_dataset  # noqa: E402

torch.set_num_threads(1)
TINY: dict[str, Any] = dict(model="tiny", batch_size=12, lr=1e-3, warmup_steps=20, progress=False)


def _pose(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def _yaw_cam(angle_rad: float) -> np.ndarray:
    """Rotation about the camera's y axis (down): a level camera's yaw."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


@pytest.fixture(scope="module")
def door_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("policy") / "door"
    generate_door_dataset(
        out, DoorDatasetConfig(episodes=4, frames=3, size=64, seed=0), progress=False
    )
    return out


@pytest.fixture(scope="module")
def trained(door_data: Path, tmp_path_factory: pytest.TempPathFactory) -> PolicyTrainReport:
    out = tmp_path_factory.mktemp("policy") / "run"
    cfg = PolicyTrainConfig(
        data=door_data, out=out, steps=300, val_data=door_data, val_every=150, **TINY
    )
    return train_policy(cfg)


# ---------------------------------------------------------------------------- actions


def test_actions_are_the_motion_to_the_next_frame_in_the_camera_frame() -> None:
    # A level camera looking north (NED): camera z = north, x = east, y = down.
    R0 = np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])
    T0 = _pose(R0, np.array([0.0, 0.0, -1.2]))
    # Then 0.5 m ahead and 0.3 m to its right, yawed 10 deg to the right.
    T1 = _pose(R0 @ _yaw_cam(np.radians(10)), T0[:3, 3] + R0 @ np.array([0.3, 0.0, 0.5]))
    a = episode_actions(np.stack([T0, T1]), "camera4")
    assert a.shape == (2, 1, 4)
    np.testing.assert_allclose(a[0, 0], [0.3, 0.0, 0.5, np.radians(10)], atol=1e-9)
    np.testing.assert_allclose(a[1, 0], 0.0)  # the last frame: arrived
    a6 = episode_actions(np.stack([T0, T1, T0]), "camera6", horizon=2)
    assert a6.shape == (3, 2, 6)
    np.testing.assert_allclose(a6[0, 0], [0.3, 0, 0.5, 0, np.radians(10), 0], atol=1e-9)
    np.testing.assert_allclose(a6[0, 1, [3, 5]], 0.0, atol=1e-9)  # back: its own frame
    np.testing.assert_allclose(a6[2], 0.0)  # past the end: zeros
    with pytest.raises(ValueError, match="action_space"):
        episode_actions(np.stack([T0, T1]), "camera5")


def test_dataset_actions_rebuild_the_expert_path(door_data: Path) -> None:
    info = json.loads((door_data / "episodes/000001/episode.json").read_text())["info"]
    T = np.asarray(info["T_ned_cam"])
    a = episode_actions(T, "camera6")[:, 0]
    for k in range(len(T) - 1):
        R, _ = cv2.Rodrigues(a[k, 3:])
        np.testing.assert_allclose(T[k] @ _pose(R, a[k, :3]), T[k + 1], atol=1e-9)
    demos = load_demonstrations(door_data, 64, "camera4", 1)
    assert demos.images.shape == (12, 3, 64, 64) and demos.images.dtype == torch.uint8
    assert demos.actions.shape == (12, 1, 4)
    forward = demos.actions[:, 0, 2].numpy()
    assert np.all(forward[0::3] > 0.5) and np.all(forward[2::3] == 0)  # ahead, then arrived


def test_twist_is_the_action_over_the_step_time_capped() -> None:
    v = camera_twist_from_action(np.array([0.1, 0.0, 0.2, 0.1]), "camera4", 1.0, 0.5, 0.8)
    np.testing.assert_allclose(v, [0.1, 0, 0.2, 0, 0.1, 0])
    fast = camera_twist_from_action(np.array([0.0, 0.0, 2.0, 2.0]), "camera4", 1.0, 0.5, 0.8)
    np.testing.assert_allclose(fast, [0, 0, 0.5, 0, 0.8, 0])
    with pytest.raises(ValueError, match="non-finite"):
        camera_twist_from_action(np.array([np.nan, 0, 0, 0]), "camera4", 1.0, 0.5, 0.8)
    with pytest.raises(ValueError, match="step_time_s"):
        camera_twist_from_action(np.zeros(4), "camera4", 0.0, 0.5, 0.8)


# ---------------------------------------------------------------------------- training


def test_tiny_policy_loss_falls_and_samples_approach_the_expert(trained: PolicyTrainReport) -> None:
    first, last = np.mean(trained.losses[:50]), np.mean(trained.losses[-50:])
    print(
        f"\nloss: first 50 steps {first:.3f}, last 50 {last:.3f}; validations {trained.validations}"
    )
    assert trained.steps == 300 and trained.stopped == "steps done"
    assert last < 0.5 * first
    log = read_loss_log(trained.out)
    assert [r["step"] for r in log if r["kind"] == "train"] == list(range(1, 301))
    v = [r for r in log if r["kind"] == "val"]
    assert [r["step"] for r in v] == [150, 300]
    # Sampled actions (on its own training frames) beat always flying the mean action.
    assert v[-1]["translation_error_m"] < v[-1]["mean_action_translation_error_m"]


def test_save_then_load_gives_identical_samples(trained: PolicyTrainReport) -> None:
    assert sorted(p.name for p in trained.model_dir.iterdir()) == [CONFIG_JSON, WEIGHTS]
    cfg = json.loads((trained.model_dir / CONFIG_JSON).read_text())
    assert cfg["format"] == "i2s-pose-diffusion" and cfg["extra"]["steps"] == 300
    loaded = PoseDiffusionPolicy.load(trained.model_dir)
    again = PoseDiffusionPolicy.load(trained.model_dir)
    rgb = np.random.default_rng(0).integers(0, 256, (128, 128, 3), dtype=np.uint8)
    a = loaded.act(rgb, 10, torch.Generator().manual_seed(3))
    b = again.act(rgb, 10, torch.Generator().manual_seed(3))
    c = again.act(rgb, 10, torch.Generator().manual_seed(4))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)  # the seed matters: it is a sampler


def test_training_is_deterministic_under_a_seed(door_data: Path, tmp_path: Path) -> None:
    def run(seed: int, name: str) -> list[float]:
        cfg = PolicyTrainConfig(data=door_data, out=tmp_path / name, steps=15, seed=seed, **TINY)
        return train_policy(cfg).losses

    a, b, c = run(0, "a"), run(0, "b"), run(1, "c")
    assert a == b
    assert a != c
    weights = [(tmp_path / n / "model" / WEIGHTS).read_bytes() for n in ("a", "b")]
    assert weights[0] == weights[1]


def test_bad_training_arguments_and_data_name_the_field_or_file(
    door_data: Path, tmp_path: Path
) -> None:
    with pytest.raises(TrainError, match="batch_size: expected >= 1, got 0"):
        PolicyTrainConfig(data=door_data, out=tmp_path, batch_size=0)
    with pytest.raises(TrainError, match="action_space"):
        PolicyTrainConfig(data=door_data, out=tmp_path, action_space="camera5")
    broken = tmp_path / "no_poses"
    shutil.copytree(door_data, broken)
    ep = broken / "episodes/000002/episode.json"
    data = json.loads(ep.read_text())
    del data["info"]["T_ned_cam"]
    ep.write_text(json.dumps(data))
    with pytest.raises(TrainError, match=r"000002/episode.json: info has no camera poses"):
        load_demonstrations(broken, 64, "camera4", 1)


def test_cli_trains_and_refuses_bad_arguments(door_data: Path, tmp_path: Path) -> None:
    runner = CliRunner()
    args = ["train-policy", "--data", str(door_data), "--out", str(tmp_path / "cli")]
    res = runner.invoke(app, [*args, "--steps", "5", "--model", "tiny", "--batch-size", "4"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "cli" / "model" / WEIGHTS).is_file()
    assert len(read_loss_log(tmp_path / "cli")) == 5 and (tmp_path / "cli" / LOSS_JSONL).is_file()
    res = runner.invoke(app, [*args, "--steps", "0"])
    assert res.exit_code == 2 and "steps: expected >= 1, got 0" in res.output
    res = runner.invoke(
        app, ["train-policy", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "x")]
    )
    assert res.exit_code == 2 and "manifest.json" in res.output


# ---------------------------------------------------------------------------- inference


def test_actions_have_the_shape_of_the_config_and_are_finite() -> None:
    rgb = np.full((240, 320, 3), 128, np.uint8)  # any size: resized to the model's
    for space, horizon, dim in (("camera4", 1, 4), ("camera6", 3, 6)):
        cfg = PolicyConfig(action_space=space, horizon=horizon, **POLICY_PRESETS["tiny"])
        a = PoseDiffusionPolicy(cfg).act(rgb, 5, torch.Generator().manual_seed(0))
        assert a.shape == (horizon, dim) and a.dtype == np.float64
        assert np.all(np.isfinite(a)) and np.all(np.abs(a) <= 1.0 + 1e-6)  # the config's range
    with pytest.raises(ValueError, match="sample_steps: expected 1..100, got 0"):
        PoseDiffusionPolicy(cfg).act(rgb, 0)


@pytest.mark.parametrize(
    ("image", "message"),
    [
        (np.zeros((64, 64), np.uint8), "expected an HxWx3 RGB image, got shape \\(64, 64\\)"),
        (np.zeros((64, 64, 4), np.uint8), "got shape \\(64, 64, 4\\)"),
        (np.zeros((0, 0, 3), np.uint8), "the image is empty"),
        (np.full((64, 64, 3), np.nan), "NaN"),
        ([[1, 2, 3]], "expected an HxWx3 numpy image, got list"),
    ],
)
def test_bad_images_get_clear_errors(image: object, message: str) -> None:
    policy = PoseDiffusionPolicy(PolicyConfig(**POLICY_PRESETS["tiny"]))
    with pytest.raises(ValueError, match=message):
        policy.act(image, 2)  # type: ignore[arg-type]


def test_missing_or_malformed_model_folders_name_the_file(
    trained: PolicyTrainReport, tmp_path: Path
) -> None:
    def broken(name: str) -> Path:
        d = tmp_path / name
        shutil.copytree(trained.model_dir, d)
        return d

    with pytest.raises(PolicyFolderError, match="nowhere' does not exist"):
        PoseDiffusionPolicy.load(tmp_path / "nowhere")
    d = broken("no_config")
    (d / CONFIG_JSON).unlink()
    with pytest.raises(PolicyFolderError, match=f"{d / CONFIG_JSON}: missing"):
        PoseDiffusionPolicy.load(d)
    d = broken("bad_json")
    (d / CONFIG_JSON).write_text("{not json")
    with pytest.raises(PolicyFolderError, match=f"{d / CONFIG_JSON}: not readable JSON"):
        PoseDiffusionPolicy.load(d)
    d = broken("bad_field")
    cfg = json.loads((d / CONFIG_JSON).read_text())
    (d / CONFIG_JSON).write_text(json.dumps({**cfg, "horizon": 0}))
    with pytest.raises(
        PolicyFolderError, match=r"config.json: PolicyConfig.horizon: expected 1..16"
    ):
        PoseDiffusionPolicy.load(d)
    d = broken("wrong_size")
    (d / CONFIG_JSON).write_text(json.dumps({**cfg, "hidden_dim": cfg["hidden_dim"] * 2}))
    with pytest.raises(PolicyFolderError, match=f"{d / WEIGHTS}: does not match config.json"):
        PoseDiffusionPolicy.load(d)
    d = broken("no_weights")
    (d / WEIGHTS).unlink()
    with pytest.raises(PolicyFolderError, match=f"{d / WEIGHTS}: missing"):
        PoseDiffusionPolicy.load(d)
    d = broken("torn_weights")
    (d / WEIGHTS).write_bytes((trained.model_dir / WEIGHTS).read_bytes()[:100])
    with pytest.raises(PolicyFolderError, match=f"{d / WEIGHTS}: not readable safetensors"):
        PoseDiffusionPolicy.load(d)
