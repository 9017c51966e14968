"""The GPU recipe: train the "small" foresight at 256 x 256 on a freshly rendered door
dataset for a fixed budget of minutes, then time generation.

1. **Data.** ``--data`` if it is a dataset folder already, else renders one there
   (``i2s-flight dataset door``: ``--episodes`` x ``--frames`` at ``--size``, ``--jobs``
   worker processes).
2. **Training.** :func:`~i2s_flight.foresight.train.train_foresight` from scratch
   (``--config``, default "small"): ``--vae-steps`` autoencoder steps, then the UNet with
   the paper's recipe (lr 5e-5, 500 warm-up steps, batch 4 x 4 accumulation, dropout
   0.05), mixed precision on CUDA, for ``--minutes`` of wall time in all (both phases,
   checkpoints and validation included). Prints steps/s, pairs/s and the loss at the
   start and the end (means of the first and last 50 steps; a quarter of a short run).
3. **Generation.** The trained folder through :class:`~i2s_flight.foresight.ip2p.IP2PForesight`
   (Euler ancestral, s_I = 1.5, s_T = 7.5): median latency at 10, 50 and 100 steps.

On a CUDA machine::

    python benchmarks/gpu_recipe.py --minutes 10

It runs on the CPU too, slowly; a budget that finishes in a few minutes::

    python benchmarks/gpu_recipe.py --minutes 1 --size 64 --episodes 4 --frames 3 \\
        --vae-steps 20 --gen-steps 10,50 --gen-repeats 1

The run folder (``--out``, default a temporary one) is the trainer's: ``model/``,
``checkpoints/``, ``validation/``, ``loss.jsonl``.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import statistics
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

if __package__ in (None, ""):  # run as a script: make ``benchmarks`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.metrics import Metric, add_json_option, write_json


def _mean(losses: list[float], first: bool) -> float | None:
    """Mean of the first (or last) 50 losses; of a quarter of them for short runs."""
    if not losses:
        return None
    k = max(1, min(50, len(losses) // 4))
    return float(np.mean(losses[:k] if first else losses[-k:]))


def _dataset(args: argparse.Namespace, console: Console) -> Path:
    from i2s_flight.datasets import DatasetError, validate

    data = Path(args.data)
    if (data / "manifest.json").is_file():
        try:
            m = validate(data)
            console.print(f"data: {data} ({m.episodes} x {m.frames_per_episode} at {m.width} px)")
            return data
        except DatasetError:
            pass  # incomplete: the generator resumes it
    from sitl.dataset_door import DoorDatasetConfig, generate_door_dataset

    cfg = DoorDatasetConfig(episodes=args.episodes, frames=args.frames, size=args.size, seed=0)
    report = generate_door_dataset(data, cfg, jobs=args.jobs)
    console.print(
        f"data: {data}, {len(report.generated)} episodes rendered in {report.seconds:.0f} s"
    )
    return data


async def _time_generation(
    model_dir: Path, data: Path, steps: list[int], repeats: int
) -> dict[int, float]:
    from i2s_flight.datasets import ForesightDataset
    from i2s_flight.foresight import Observation
    from i2s_flight.foresight.ip2p import IP2PForesight
    from i2s_flight.types import Frame, Intrinsics

    ds = ForesightDataset(data)
    s = ds[0]
    h, w = s.input_rgb.shape[:2]
    intr = Intrinsics.from_fov(w, h, 60.0)
    aux = tuple(Frame(rgb=a, stamp_s=0.0, intrinsics=intr) for a in s.aux_input_rgb.values())
    obs = Observation(Frame(rgb=s.input_rgb, stamp_s=0.0, intrinsics=intr), aux_frames=aux)
    fs = IP2PForesight(model_dir, steps=2)
    out: dict[int, float] = {}
    try:
        await fs.imagine(obs, s.prompt)  # loads the weights and warms up
        for n in steps:
            fs.steps = n
            times = [(await fs.imagine(obs, s.prompt)).info["latency_s"] for _ in range(repeats)]
            out[n] = float(statistics.median(times))
    finally:
        await fs.close()
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--minutes", type=float, default=10.0, help="training budget, both phases")
    p.add_argument("--data", default="data/door-recipe", help="dataset folder (rendered if absent)")
    p.add_argument("--out", default=None, help="run folder (default: a temporary one)")
    p.add_argument("--episodes", type=int, default=64)
    p.add_argument("--frames", type=int, default=9)
    p.add_argument("--size", type=int, default=256, help="image size of data and model, px")
    p.add_argument("--jobs", type=int, default=4, help="dataset worker processes")
    p.add_argument("--config", default="small", help="model config (tiny, small)")
    p.add_argument("--vae-steps", type=int, default=500, help="autoencoder steps first")
    p.add_argument("--batch-size", type=int, default=4)
    p.add_argument("--grad-accum", type=int, default=4)
    p.add_argument("--lr", type=float, default=5e-5)
    p.add_argument("--gen-steps", default="10,50,100", help="denoising steps to time")
    p.add_argument("--gen-repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=None, help="torch threads on the CPU")
    add_json_option(p)
    args = p.parse_args(argv)

    import diffusers.utils.logging as diffusers_logging
    import torch
    import transformers.utils.logging as transformers_logging

    from i2s_flight.foresight.train import TrainConfig, train_foresight

    diffusers_logging.disable_progress_bar()
    transformers_logging.disable_progress_bar()
    if args.threads:
        torch.set_num_threads(args.threads)
    console = Console()
    cuda = torch.cuda.is_available()
    device = torch.cuda.get_device_name(0) if cuda else f"CPU ({torch.get_num_threads()} threads)"
    console.print(f"[bold]GPU recipe[/] on {device}, torch {torch.__version__}")
    # 1. Data.
    data = _dataset(args, console)
    with tempfile.TemporaryDirectory(prefix="i2s-recipe-") as tmp:
        out = Path(args.out) if args.out else Path(tmp) / "run"
        # 2. Training for the budget.
        cfg = TrainConfig(
            data=data, out=out, config=args.config, image_size=args.size,
            steps=30_000, lr=args.lr, batch_size=args.batch_size, grad_accum=args.grad_accum,
            vae_steps=args.vae_steps, max_minutes=args.minutes, checkpoint_every=1000,
            validate_every=1000, resume=args.out is not None,
        )  # fmt: skip
        if cuda:
            torch.cuda.reset_peak_memory_stats()
        report = train_foresight(cfg)
        unet, vae = report.losses("unet"), report.losses("vae")
        summary: dict[str, Any] = {
            "device": device,
            "precision": report.precision,
            "config": args.config,
            "size_px": args.size,
            "vae_steps": report.vae_step,
            "vae_steps_per_s": report.steps_per_s("vae"),
            "vae_loss_start": _mean(vae, first=True),
            "vae_loss_end": _mean(vae, first=False),
            "unet_steps": report.step,
            "unet_steps_per_s": report.steps_per_s("unet"),
            "pairs_per_s": report.steps_per_s("unet") * args.batch_size * args.grad_accum,
            "loss_start": _mean(unet, first=True),
            "loss_end": _mean(unet, first=False),
            "train_s": report.seconds,
            "stopped": report.stopped,
        }
        if cuda:
            summary["peak_gpu_mem_gib"] = torch.cuda.max_memory_allocated() / 2**30
        t = Table(title=f"training: {args.config} at {args.size} px, {args.minutes:g} min budget")
        t.add_column("")
        t.add_column("value", justify="right")
        for k, v in summary.items():
            t.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v))
        console.print(t)
        # 3. Generation latency of the trained model.
        steps = [int(x) for x in args.gen_steps.split(",") if x]
        gen = asyncio.run(_time_generation(report.model_dir, data, steps, args.gen_repeats))
        summary["generation_s"] = gen
        t = Table(title=f"generation (IP2PForesight, {args.size} px, median of {args.gen_repeats})")
        t.add_column("steps", justify="right")
        t.add_column("latency", justify="right")
        t.add_column("per step", justify="right")
        for n, s in gen.items():
            t.add_row(str(n), f"{s * 1e3:.0f} ms", f"{s / n * 1e3:.1f} ms")
        console.print(t)
        print(json.dumps(summary))
        write_json(args.json, "gpu_recipe", recipe_metrics(summary), device=device)
        return summary


def recipe_metrics(summary: dict[str, Any]) -> list[Metric]:
    def num(key: str) -> float:  # None (no step logged) -> NaN, written as null
        v = summary[key]
        return float("nan") if v is None else float(v)

    out = [
        Metric("UNet steps per second", num("unet_steps_per_s"), "steps/s"),
        Metric("training pairs per second", num("pairs_per_s"), "pairs/s"),
        Metric("UNet loss, start", num("loss_start"), "loss"),
        Metric("UNet loss, end", num("loss_end"), "loss", ref="UNet loss, start"),
    ]
    for n, s in summary["generation_s"].items():
        out.append(Metric(f"generation latency, {n} steps", s * 1e3, "ms"))
    return out


if __name__ == "__main__":
    main()
