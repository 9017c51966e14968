"""Foresight cost: generation latency of the ``ip2p`` backend, and what generating does to
a 50 Hz setpoint stream on the same machine.

1. **Latency.** A random tiny model (``build_pipeline("tiny")``, the VAE downsamples 8x)
   saved at 64, 128 and 256 px, loaded through the real backend
   (:class:`~i2s_flight.foresight.ip2p.IP2PForesight`, Euler ancestral, 3-way guidance
   s_I = 1.5, s_T = 7.5); median ``imagine()`` latency over ``--repeats`` calls per size
   and step count (10, 25, 50), after one warm-up call. On the CPU, and on CUDA too when
   there is a GPU (float16 there). A random model costs what a trained one does.
2. **Jitter.** An asyncio ticker on an absolute 50 Hz schedule, as the runtime's setpoint
   stream (``RuntimeCore._command_stream``) runs: ``|interval - period|`` between ticks
   (median, p99, max) and the ticks later than 1.5 periods, for ``--seconds`` idle and
   for ``--seconds`` while the backend imagines back to back in its worker thread (the
   largest size, 256 px by default, 25 steps, CPU).

    python benchmarks/foresight.py [--repeats 3] [--seconds 5] [--threads 1] [--no-cuda]
        [--sizes 64,128,256] [--json PATH]

``--threads``: ``torch.set_num_threads`` (1 by default: the machine is shared; the
flight stack leaves the other core to the controller).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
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
from i2s_flight.foresight import Observation
from i2s_flight.foresight.ip2p import IP2PForesight
from i2s_flight.types import Frame, Intrinsics

SIZES_PX = (64, 128, 256)
STEPS = (10, 25, 50)
RATE_HZ = 50.0
PROMPT = "cross the door"


def _frame(size: int) -> Frame:
    rng = np.random.default_rng(size)
    blocks = rng.integers(0, 256, (8, 8, 3))
    rgb = np.kron(blocks, np.ones((size // 8, size // 8, 1))).astype(np.uint8)
    return Frame(rgb=rgb, stamp_s=1.0, intrinsics=Intrinsics.from_fov(size, size, 60.0))


def _save_models(root: Path, sizes: tuple[int, ...] = SIZES_PX) -> dict[int, Path]:
    from i2s_flight.foresight.models import build_pipeline, save_model

    out = {}
    for size in sizes:
        out[size] = save_model(
            build_pipeline("tiny", seed=0, image_size=size), root / f"tiny-{size}"
        )
    return out


async def _latencies(
    models: dict[int, Path], device: str, repeats: int, threads: int
) -> dict[tuple[int, int], float]:
    """Median imagine() latency in seconds per (size, steps)."""
    out: dict[tuple[int, int], float] = {}
    for size, folder in models.items():
        fs = IP2PForesight(folder, steps=1, device=device, torch_threads=threads)
        obs = Observation(_frame(size))
        try:
            await fs.imagine(obs, PROMPT)  # loads the weights; warms the kernels
            for steps in STEPS:
                fs.steps = steps
                times = []
                for _ in range(repeats):
                    sub = await fs.imagine(obs, PROMPT)
                    times.append(float(sub.info["latency_s"]))
                out[(size, steps)] = statistics.median(times)
        finally:
            await fs.close()
    return out


async def _ticker(seconds: float) -> np.ndarray:
    """Tick times of an absolute-schedule 50 Hz loop for ``seconds`` (the runtime's rule:
    no drift; after a stall, resume instead of bursting)."""
    loop = asyncio.get_running_loop()
    period = 1.0 / RATE_HZ
    stamps: list[float] = []
    end = loop.time() + seconds
    next_t = loop.time() + period
    while loop.time() < end:
        delay = next_t - loop.time()
        if delay > 0:
            await asyncio.sleep(delay)
        stamps.append(loop.time())
        next_t += period
        if next_t < loop.time():
            next_t = loop.time() + period
    return np.array(stamps)


async def _jitter(
    folder: Path, seconds: float, threads: int, size: int = 256
) -> dict[str, dict[str, float]]:
    period = 1.0 / RATE_HZ
    fs = IP2PForesight(folder, steps=25, device="cpu", torch_threads=threads)
    obs = Observation(_frame(size))
    await fs.load()
    await fs.imagine(obs, PROMPT)
    subgoals = 0

    async def imagine_forever() -> None:
        nonlocal subgoals
        while True:
            await fs.imagine(obs, PROMPT)
            subgoals += 1

    results: dict[str, dict[str, float]] = {}
    try:
        idle = await _ticker(seconds)
        task = asyncio.create_task(imagine_forever())
        try:
            busy = await _ticker(seconds)
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
    finally:
        await fs.close()
    for name, stamps in (("idle", idle), ("imagining", busy)):
        j = np.abs(np.diff(stamps) - period) * 1e3
        results[name] = {
            "ticks": float(len(stamps)),
            "median_ms": float(np.median(j)),
            "p99_ms": float(np.percentile(j, 99)),
            "max_ms": float(j.max()),
            "late": float(np.sum(np.diff(stamps) > 1.5 * period)),
            "subgoals": float(subgoals if name == "imagining" else 0),
        }
    return results


def main(argv: list[str] | None = None) -> dict[str, Any]:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--repeats", type=int, default=3, help="timed imagine() calls per cell")
    p.add_argument("--seconds", type=float, default=5.0, help="ticker run, idle and busy")
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--no-cuda", action="store_true", help="skip the GPU even if there is one")
    p.add_argument("--sizes", default=",".join(map(str, SIZES_PX)), help="image sizes, px")
    add_json_option(p)
    args = p.parse_args(argv)
    try:
        sizes = tuple(sorted({int(x) for x in args.sizes.split(",") if x.strip()}))
    except ValueError:
        p.error(f"--sizes: expected comma-separated integers, got {args.sizes!r}")
    if not sizes or any(s < 8 or s % 8 for s in sizes):
        p.error(f"--sizes: expected multiples of 8 (the VAE downsamples 8x), got {args.sizes!r}")
    import diffusers.utils.logging as diffusers_logging
    import torch
    import transformers.utils.logging as transformers_logging

    torch.set_num_threads(args.threads)
    diffusers_logging.disable_progress_bar()  # "Loading pipeline components" etc.
    transformers_logging.disable_progress_bar()
    console = Console()
    devices = ["cpu"] + (["cuda"] if torch.cuda.is_available() and not args.no_cuda else [])
    report: dict[str, Any] = {"latency_s": {}, "jitter": {}}
    metrics = [Metric("setpoint period at 50 Hz", 1e3 / RATE_HZ, "ms")]
    with tempfile.TemporaryDirectory(prefix="i2s-bench-foresight-") as tmp:
        models = _save_models(Path(tmp), sizes)
        # 1. Latency per device, size and step count.
        for device in devices:
            lat = asyncio.run(_latencies(models, device, args.repeats, args.threads))
            report["latency_s"][device] = {f"{s}px/{n}": v for (s, n), v in lat.items()}
            name = (
                torch.cuda.get_device_name(0)
                if device == "cuda"
                else f"CPU, {args.threads} thread(s)"
            )
            t = Table(title=f"ip2p tiny: imagine() latency, median of {args.repeats} ({name})")
            t.add_column("size")
            for n in STEPS:
                t.add_column(f"{n} steps", justify="right")
            t.add_column("per step", justify="right")
            for s in sizes:
                per_step = (lat[(s, STEPS[-1])] - lat[(s, STEPS[0])]) / (STEPS[-1] - STEPS[0])
                metrics += [
                    Metric(f"latency per denoising step, {s} px, {device}", per_step * 1e3, "ms"),
                    Metric(
                        f"latency, {STEPS[-1]} steps, {s} px, {device}",
                        lat[(s, STEPS[-1])] * 1e3,
                        "ms",
                        ref="setpoint period at 50 Hz",
                    ),
                ]
                t.add_row(
                    f"{s} px",
                    *(f"{lat[(s, n)] * 1e3:.0f} ms" for n in STEPS),
                    f"{per_step * 1e3:.1f} ms",
                )
            console.print(t)
        # 2. The setpoint stream's jitter, idle and while imagining.
        big = sizes[-1]
        jit = asyncio.run(_jitter(models[big], args.seconds, args.threads, big))
        report["jitter"] = jit
    t = Table(
        title=f"{RATE_HZ:.0f} Hz asyncio ticker, {args.seconds:.0f} s each: |interval - period|"
        f" (imagining: {big} px, 25 steps, CPU, back to back in the worker thread)"
    )
    for col in ("while", "ticks", "median", "p99", "max", "late >1.5T", "subgoals"):
        t.add_column(col, justify="right" if col != "while" else "left")
    for name, r in jit.items():
        t.add_row(
            name, f"{r['ticks']:.0f}", f"{r['median_ms']:.2f} ms", f"{r['p99_ms']:.2f} ms",
            f"{r['max_ms']:.2f} ms", f"{r['late']:.0f}", f"{r['subgoals']:.0f}",
        )  # fmt: skip
    console.print(t)
    idle = "ticker jitter p99, idle"
    metrics += [
        Metric(idle, jit["idle"]["p99_ms"], "ms"),
        Metric(f"ticker jitter p99, imagining {big} px", jit["imagining"]["p99_ms"], "ms", idle),
        Metric("late ticks (> 1.5 periods), imagining", jit["imagining"]["late"], "count"),
    ]
    write_json(args.json, "foresight", metrics, threads=args.threads, repeats=args.repeats)
    return report


if __name__ == "__main__":
    main()
