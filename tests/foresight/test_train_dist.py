"""Data-parallel training of the ``ip2p`` foresight (i2s_flight.foresight.train_dist) as a
user starts it, with ``accelerate launch``: two real CPU processes over gloo train the
model one process trains (the same losses step for step, the same weights up to the
order of float sums), one process under ``accelerate launch`` is the plain trainer bit for
bit, and a batch that does not divide among the processes is refused in one line."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("diffusers")
pytest.importorskip("accelerate")
pytest.importorskip("pybullet")

from safetensors.torch import load_file  # noqa: E402

from i2s_flight.foresight.train import TrainError, read_loss_log  # noqa: E402
from i2s_flight.foresight.train_dist import Shard, open_shard  # noqa: E402
from sitl.dataset_door import DoorDatasetConfig, generate_door_dataset  # noqa: E402

pytestmark = pytest.mark.filterwarnings("ignore:__array__ implementation:DeprecationWarning")
ROOT = Path(__file__).resolve().parents[2]
# A VAE phase, then UNet steps with accumulation and a checkpoint on the way.
ARGS = ["--config", "tiny", "--size", "64", "--steps", "6", "--vae-steps", "4",
        "--batch-size", "4", "--grad-accum", "2", "--validate-every", "0",
        "--checkpoint-every", "3", "--warmup-steps", "0", "--lr", "1e-3", "--no-progress"]  # fmt: skip
UNET = "unet/diffusion_pytorch_model.safetensors"


@pytest.fixture(scope="module")
def door_data(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("dist") / "door"
    generate_door_dataset(
        out, DoorDatasetConfig(episodes=4, frames=3, size=64, seed=0), progress=False
    )
    return out


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _env() -> dict[str, str]:
    # One thread per process, so one process and two see the same per-thread sums.
    return {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}


def _train(data: Path, out: Path, processes: int, *extra: str) -> subprocess.CompletedProcess[str]:
    """``i2s-flight train-foresight`` alone (processes 0) or under ``accelerate launch``."""
    cmd = [sys.executable, "-m", "i2s_flight.app.cli", "train-foresight"]
    if processes:
        launcher = [sys.executable, "-m", "accelerate.commands.launch", "--num_processes",
                    str(processes), "--num_machines", "1", "--mixed_precision", "no",
                    "--dynamo_backend", "no", "--main_process_port", str(_free_port())]  # fmt: skip
        if processes > 1:
            launcher.insert(3, "--multi_gpu")  # several processes; on a CPU machine: gloo
        cmd = [*launcher, "-m", "i2s_flight.app.cli", "train-foresight"]
    args = [*cmd, "--data", str(data), "--out", str(out), "--device", "cpu", *ARGS, *extra]
    return subprocess.run(
        args, env=_env(), cwd=ROOT, capture_output=True, text=True, timeout=300, check=False
    )


@pytest.fixture(scope="module")
def alone(door_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("dist") / "alone"
    run = _train(door_data, out, 0)
    assert run.returncode == 0, run.stderr
    return out


def _losses(out: Path) -> list[tuple[str, int, float]]:
    return [(r["phase"], r["step"], r["loss"]) for r in read_loss_log(out) if "loss" in r]


def test_two_cpu_processes_train_the_model_one_process_trains(
    door_data: Path, alone: Path, tmp_path: Path
) -> None:
    out = tmp_path / "two"
    run = _train(door_data, out, 2)
    assert run.returncode == 0, run.stderr
    # One report, from the main process, naming both.
    reports = [line for line in run.stdout.splitlines() if "steps (" in line]
    assert len(reports) == 1 and "x 2 processes" in reports[0], run.stdout
    # The same micro-batches split in two: the same loss at every step (VAE and UNet).
    one, two = _losses(alone), _losses(out)
    assert [(p, s) for p, s, _ in two] == [(p, s) for p, s, _ in one]
    assert len([p for p, _, _ in two if p == "unet"]) == 6
    for (_, _, a), (_, _, b) in zip(one, two, strict=True):
        assert b == pytest.approx(a, rel=1e-5)
    # Written once, by the main process: one line per step, the checkpoints, the model.
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["unet-000003", "unet-000006"]
    info = json.loads((out / "model" / "i2s_model.json").read_text())
    assert info["extra"]["training"]["processes"] == 2
    # The weights: the two runs differ by far less than training moved them.
    w1, w2 = load_file(alone / "model" / UNET), load_file(out / "model" / UNET)
    w0 = load_file(out / "checkpoints" / "unet-000003" / "model" / UNET)
    apart = sum(float((w1[k] - w2[k]).abs().sum()) for k in w1)
    moved = sum(float((w1[k] - w0[k]).abs().sum()) for k in w1)
    assert apart < 0.02 * moved, (apart, moved)


@pytest.mark.slow
def test_one_process_under_accelerate_launch_is_the_plain_trainer(
    door_data: Path, alone: Path, tmp_path: Path
) -> None:
    out = tmp_path / "one"
    run = _train(door_data, out, 1)
    assert run.returncode == 0, run.stderr
    assert _losses(out) == _losses(alone)  # bit for bit
    w1, w2 = load_file(alone / "model" / UNET), load_file(out / "model" / UNET)
    assert all(torch.equal(w1[k], w2[k]) for k in w1)


@pytest.mark.slow
def test_a_batch_that_does_not_divide_among_the_processes_is_refused(
    door_data: Path, tmp_path: Path
) -> None:
    run = _train(door_data, tmp_path / "odd", 2, "--batch-size", "3")
    assert run.returncode != 0
    lines = [ln for ln in run.stderr.splitlines() if ln.startswith("train-foresight:")]
    assert lines and "does not divide among 2 processes" in lines[0], run.stderr
    assert "phase" not in run.stdout  # refused before any training step
    assert not (tmp_path / "odd" / "loss.jsonl").exists()


def test_each_process_takes_an_equal_slice_and_one_process_all(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    assert [Shard(r, 4).rows(8, "batch_size") for r in range(4)] == [
        slice(0, 2),
        slice(2, 4),
        slice(4, 6),
        slice(6, 8),
    ]
    assert Shard().rows(3, "batch_size") == slice(0, 3)
    with pytest.raises(TrainError, match="batch_size 6 does not divide among 4 processes"):
        Shard(1, 4).rows(6, "batch_size")
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    assert open_shard() == Shard()  # not launched: one process, accelerate not touched
