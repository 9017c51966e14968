"""Training the ``ip2p`` foresight (i2s_flight.foresight.train) on a real door dataset
rendered by the datasets module (4 episodes x 3 frames at 64 px): the tiny model from
scratch (VAE phase, then the UNet), its loss curve, checkpoints and resume, the final
folder through ``IP2PForesight``, and a multi-view model widened from the single-view one.
A learning rate of 1e-3 (the paper's 5e-5 is for 30,000 steps) and no accumulation keep
it to a few hundred steps."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("diffusers")
pytest.importorskip("pybullet")

from typer.testing import CliRunner  # noqa: E402

from i2s_flight.app.cli import app  # noqa: E402
from i2s_flight.datasets import DatasetWriter, DoorDataset, ForesightDataset, write_episode  # noqa: E402
from i2s_flight.datasets.format import read_png  # noqa: E402
from i2s_flight.foresight import Observation, imagine_checked  # noqa: E402
from i2s_flight.foresight.ip2p import IP2PForesight  # noqa: E402
from i2s_flight.foresight.models import load_model, read_manifest  # noqa: E402
from i2s_flight.foresight.train import (  # noqa: E402
    LOSS_JSONL,
    TrainConfig,
    TrainError,
    TrainReport,
    list_checkpoints,
    read_loss_log,
    train_foresight,
)
from i2s_flight.types import Frame, Intrinsics  # noqa: E402
from sitl.dataset_door import DoorDatasetConfig, generate_door_dataset  # noqa: E402

torch.set_num_threads(1)
pytestmark = pytest.mark.filterwarnings("ignore:__array__ implementation:DeprecationWarning")
PROMPT = "cross the door"
# Shared by every run here; each test adds data, out, steps and what it checks.
FAST: dict[str, Any] = dict(
    config="tiny",
    image_size=64,
    batch_size=4,
    grad_accum=1,
    lr=1e-3,
    warmup_steps=0,
    vae_lr=1e-3,
    vae_steps=30,
    validation_samples=2,
    validation_inference_steps=3,
    progress=False,
)
STEPS = 150


@pytest.fixture(scope="module")
def door_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("train") / "door"
    generate_door_dataset(
        out, DoorDatasetConfig(episodes=4, frames=3, size=64, seed=0), progress=False
    )
    return out


@pytest.fixture(scope="module")
def trained(door_data: Path, tmp_path_factory: pytest.TempPathFactory) -> TrainReport:
    """The tiny model from scratch: 30 VAE steps, then 150 UNet steps; checkpoints every
    70 steps (the last two kept: 140 and the final 150), validation every 100."""
    out = tmp_path_factory.mktemp("train") / "run"
    cfg = TrainConfig(
        data=door_data, out=out, steps=STEPS, checkpoint_every=70, validate_every=100, **FAST
    )
    return train_foresight(cfg)


def _frame(rgb: np.ndarray) -> Frame:
    h, w = rgb.shape[:2]
    return Frame(rgb=rgb, stamp_s=1.0, intrinsics=Intrinsics.from_fov(w, h, 60.0))


async def test_training_from_scratch_lowers_the_loss_and_writes_its_folder(
    trained: TrainReport, door_data: Path
) -> None:
    vae, unet = trained.losses("vae"), trained.losses("unet")
    assert (len(vae), len(unet), trained.step, trained.stopped) == (30, STEPS, STEPS, "done")
    # 1. Both phases learn: the autoencoder's reconstruction and the denoiser's epsilon MSE.
    assert np.mean(vae[-10:]) < 0.8 * np.mean(vae[:10]), vae
    assert np.mean(unet[-50:]) < 0.8 * np.mean(unet[:50]), unet[::10]
    # 2. The VAE's scaling factor is 1 / std of its latents, saved with the model.
    (cal,) = [r for r in trained.history if r["phase"] == "calibration"]
    assert cal["scaling_factor"] == pytest.approx(1.0 / cal["latent_std"])
    pipe = load_model(trained.model_dir, device="cpu")
    assert pipe.vae.config.scaling_factor == pytest.approx(cal["scaling_factor"])
    # 3. loss.jsonl holds a line per step and per validation (at 100 and at the end).
    log = read_loss_log(trained.out)
    assert log == json.loads(json.dumps(trained.history))
    assert [r["step"] for r in log if r["phase"] == "unet"] == list(range(1, STEPS + 1))
    vals = [r for r in log if r["phase"] == "validation"]
    assert [r["step"] for r in vals] == [100, STEPS]
    assert all(r["pe_generated"] > 0 and r["pe_input"] > 0 for r in vals)
    # 4. Validation grids: a row per validation pair, input | target | generated.
    grid = read_png(trained.out / vals[-1]["image"])
    assert grid.shape == (2 * 64 + 2, 3 * 64 + 2 * 2, 3)
    first_input = DoorDataset(door_data)[0].input_rgb
    assert np.array_equal(grid[:64, :64], first_input)
    assert (trained.out / "validation" / "vae-000030.png").is_file()  # input | reconstruction
    # 5. Checkpoints: the last two kept.
    assert [c.name for c in list_checkpoints(trained.out)] == ["unet-000140", "unet-000150"]
    # 6. The final folder is an ip2p model: its manifest, and IP2PForesight generates.
    info = read_manifest(trained.model_dir)
    assert (info.config, info.n_aux_views, info.image_size, info.prompt) == ("tiny", 0, 64, PROMPT)
    assert info.extra["training"]["steps"] == STEPS
    fs = IP2PForesight(trained.model_dir, steps=3)
    try:
        sub = await imagine_checked(fs, Observation(_frame(first_input)), PROMPT, 60.0)
    finally:
        await fs.close()
    assert sub.rgb.shape == (64, 64, 3) and sub.rgb.dtype == np.uint8


def test_a_resumed_run_continues_the_same_loss_curve(
    trained: TrainReport, door_data: Path, tmp_path: Path
) -> None:
    # The run as if it had been stopped right after its checkpoint at step 140.
    out = tmp_path / "run"
    shutil.copytree(trained.out, out)
    shutil.rmtree(out / "checkpoints" / "unet-000150")
    shutil.rmtree(out / "model")
    cfg = TrainConfig(
        data=door_data, out=out, steps=STEPS, checkpoint_every=70, validate_every=100, **FAST
    )
    # 1. Without resume it refuses the folder; with another curve-shaping value too.
    with pytest.raises(TrainError, match="holds a training run already"):
        train_foresight(cfg)
    with pytest.raises(TrainError, match=r"lr: checkpoint 0\.001, now 0\.002"):
        train_foresight(replace(cfg, resume=True, lr=2e-3))
    # 2. Resumed: steps 141..150, the very losses the uninterrupted run drew.
    report = train_foresight(replace(cfg, resume=True))
    assert report.resumed_from is not None and report.resumed_from.name == "unet-000140"
    resumed = [(r["step"], r["loss"]) for r in report.history if r["phase"] == "unet"]
    assert [s for s, _ in resumed] == list(range(141, STEPS + 1))
    original = trained.losses("unet")[140:]
    assert [loss for _, loss in resumed] == original  # bit for bit (CPU, one thread)
    # 3. The log reads as one run: every step once, in order.
    log = read_loss_log(out)
    assert [r["step"] for r in log if r["phase"] == "unet"] == list(range(1, STEPS + 1))
    assert len(log) == len(read_loss_log(trained.out))
    assert (out / "model" / "i2s_model.json").is_file()


def test_a_time_budget_stops_in_the_vae_phase_and_resume_finishes_it(
    trained: TrainReport, door_data: Path, tmp_path: Path
) -> None:
    out = tmp_path / "budget"
    cfg = TrainConfig(
        data=door_data, out=out, steps=2, checkpoint_every=1, validate_every=0,
        **{**FAST, "vae_steps": 3},
    )  # fmt: skip
    # 1. A budget that runs out at once: one VAE step, checkpointed, no UNet step.
    first = train_foresight(replace(cfg, max_minutes=1e-6))
    assert (first.stopped, first.vae_step, first.step) == ("time budget", 1, 0)
    assert [c.name for c in list_checkpoints(out)] == ["vae-000001"]
    # 2. Resumed: VAE steps 2 and 3 (the losses of any run with this seed: the 30-step
    # one's too), the calibration, then the UNet.
    second = train_foresight(replace(cfg, resume=True))
    assert (second.stopped, second.vae_step, second.step) == ("done", 3, 2)
    assert second.losses("vae") == trained.losses("vae")[1:3]
    assert [r["phase"] for r in read_loss_log(out)] == [
        "vae", "vae", "vae", "calibration", "unet", "unet"
    ]  # fmt: skip


def _mirrored_copy(src: Path, dst: Path) -> Path:
    """SYNTHETIC multi-view data: the door set plus an auxiliary view "mirror" that is the
    main frame flipped left-right (the door generator has a single camera)."""
    ds = DoorDataset(src)
    m = replace(
        ds.manifest,
        kind="door-mirror",
        views=("front", "mirror"),
        generator="tests.foresight.test_train (front flipped left-right as 'mirror')",
        complete=False,
    )
    with DatasetWriter(dst, m) as writer:
        for e in range(m.episodes):
            frames = ds.frames(e)
            mirror = [np.ascontiguousarray(f[:, ::-1]) for f in frames]
            write_episode(dst, m, e, {"front": frames, "mirror": mirror}, prompt=PROMPT)
        writer.finish()
    return dst


async def test_a_multi_view_model_widened_from_the_single_view_one_trains_and_generates(
    trained: TrainReport, door_data: Path, tmp_path: Path
) -> None:
    data = _mirrored_copy(door_data, tmp_path / "door-mirror")
    out = tmp_path / "mv"
    cfg = TrainConfig(
        data=data, out=out, init=trained.model_dir, steps=0, checkpoint_every=0,
        validate_every=0, **{**FAST, "vae_steps": None},
    )  # fmt: skip
    # 1. Zero steps: conv_in widened to a second view, its new channels zero, old ones kept.
    first = train_foresight(cfg)
    assert first.vae_step == 0  # a model given with --init keeps its VAE
    old = load_model(trained.model_dir, device="cpu").unet.conv_in.weight.detach()
    wide = load_model(first.model_dir, device="cpu").unet.conv_in.weight.detach()
    assert wide.shape[1] == 12 and old.shape[1] == 8
    assert torch.equal(wide[:, :8], old) and not wide[:, 8:].any()
    # 2. Five steps more (resume, a larger --steps): the aux channels learn.
    report = train_foresight(replace(cfg, steps=5, resume=True, validate_every=5))
    assert [r["step"] for r in report.history if r["phase"] == "unet"] == [1, 2, 3, 4, 5]
    grid = read_png(out / "validation" / "unet-000005.png")
    assert grid.shape[1] == 4 * 64 + 3 * 2  # input | mirror | target | generated
    trained_w = load_model(report.model_dir, device="cpu").unet.conv_in.weight.detach()
    assert trained_w[:, 8:].abs().max() > 0
    assert read_manifest(report.model_dir).n_aux_views == 1
    # 3. It generates through IP2PForesight, and the aux view conditions it.
    rgb = ForesightDataset(data)[0].input_rgb
    fs = IP2PForesight(report.model_dir, steps=3)
    try:
        obs = Observation(_frame(rgb), aux_frames=(_frame(np.ascontiguousarray(rgb[:, ::-1])),))
        sub = await imagine_checked(fs, obs, PROMPT, 60.0)
        other = Observation(_frame(rgb), aux_frames=(_frame(np.zeros_like(rgb)),))
        sub_other = await imagine_checked(fs, other, PROMPT, 60.0)
    finally:
        await fs.close()
    assert sub.rgb.shape == (64, 64, 3) and sub.info["n_aux_views"] == 1
    assert np.abs(sub.rgb.astype(int) - sub_other.rgb).max() > 0


def test_the_trainer_imports_no_flight_link_or_simulator() -> None:
    code = (
        "import sys, i2s_flight.foresight.train\n"
        "bad = {'pymavlink', 'mavsdk', 'pybullet', 'zenoh', 'sitl', 'mission_skills'}\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in bad))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "[]"


def test_the_cli_trains_and_refuses_bad_options(door_data: Path, tmp_path: Path) -> None:
    out = tmp_path / "cli"
    args = ["train-foresight", "--data", str(door_data), "--out", str(out)]
    small = ["--config", "tiny", "--size", "64", "--steps", "2", "--vae-steps", "1",
             "--grad-accum", "1", "--validate-every", "0", "--no-progress"]  # fmt: skip
    result = CliRunner().invoke(app, [*args, *small])
    assert result.exit_code == 0, result.output
    assert "2 steps" in result.output and str(out / "model") in result.output
    assert len([r for r in read_loss_log(out) if r["phase"] == "unet"]) == 2
    assert (out / LOSS_JSONL).is_file()
    bad = CliRunner().invoke(app, [*args, "--config", "huge"])
    assert bad.exit_code == 2 and "huge" in bad.output
    both = CliRunner().invoke(app, [*args, "--config", "tiny", "--init", str(out / "model")])
    assert both.exit_code == 2 and "--init" in both.output
    args[-1] = str(tmp_path / "cli-fp16")
    cpu_fp16 = CliRunner().invoke(
        app, [*args, *small, "--mixed-precision", "fp16", "--device", "cpu"]
    )
    assert cpu_fp16.exit_code == 2 and "needs a CUDA device" in cpu_fp16.output


@pytest.mark.gpu
def test_mixed_precision_training_on_cuda(door_data: Path, tmp_path: Path) -> None:
    if not torch.cuda.is_available():
        pytest.skip("no CUDA device")
    for precision in ("fp16", "bf16"):
        out = tmp_path / precision
        cfg = TrainConfig(
            data=door_data, out=out, steps=40, checkpoint_every=20, validate_every=40,
            mixed_precision=precision, device="cuda", **FAST,
        )  # fmt: skip
        report = train_foresight(cfg)
        assert report.precision == precision and report.device.startswith("cuda")
        losses = report.losses("unet")
        assert all(np.isfinite(losses)) and np.mean(losses[-10:]) < np.mean(losses[:10])
        read_manifest(report.model_dir)
