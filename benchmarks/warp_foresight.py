"""Subgoal latency of the ``warp`` foresight (the shipped door model) on one CPU core.

The real backend (:class:`~i2s_flight.foresight.warp.WarpForesight`, one torch thread)
imagines subgoals from rendered-size frames at 64, 128 and 256 px; the median
``imagine()`` latency over ``--repeats`` calls per size after one warm-up call, against
the issue's goal of 100 ms at 256 px and the 50 Hz setpoint period (the stream never
waits on it: the work runs in the backend's thread). The model is ``--model`` (default:
the shipped ``models/door_cross``; a random one of the same config where it is missing,
which costs the same).

    python benchmarks/warp_foresight.py [--repeats 20] [--model DIR] [--json PATH]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

if __package__ in (None, ""):  # run as a script: make ``benchmarks`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.metrics import Metric, add_json_option, write_json

SHIPPED = Path(__file__).resolve().parents[1] / "models" / "door_cross"
SIZES = (64, 128, 256)


async def _latencies(model_dir: Path, repeats: int) -> dict[int, float]:
    from i2s_flight.foresight.base import Observation
    from i2s_flight.foresight.warp import WarpForesight
    from i2s_flight.types import Frame, Intrinsics

    fs = WarpForesight(model_dir, torch_threads=1)
    await fs.load()
    rng = np.random.default_rng(0)
    out = {}
    for size in SIZES:
        K = Intrinsics.from_fov(size, size, 60.0)
        frame = Frame(rng.integers(0, 255, (size, size, 3), dtype=np.uint8), 0.0, K, 0)
        await fs.imagine(Observation(frame), fs.prompts[0])
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            await fs.imagine(Observation(frame), fs.prompts[0])
            times.append(time.perf_counter() - t0)
        out[size] = statistics.median(times)
    await fs.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--model", type=Path, default=SHIPPED)
    add_json_option(ap)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        model = args.model
        which = str(model)
        if not (model / "config.json").is_file():
            from i2s_flight.foresight.warp_model import WarpNet, WarpNetConfig, save_warp_model

            model = save_warp_model(WarpNet(WarpNetConfig()), Path(tmp) / "random")
            which = "a random model of the shipped config (no trained model found)"
        lat = asyncio.run(_latencies(model, args.repeats))
    table = Table(title=f"warp foresight: imagine() latency, median of {args.repeats}, 1 thread")
    for col in ("size", "latency ms", "/ 100 ms goal", "/ 20 ms (50 Hz period)"):
        table.add_column(col, justify="right")
    for size, s in lat.items():
        table.add_row(f"{size} px", f"{s * 1e3:.1f}", f"{s / 0.1:.2f}", f"{s / 0.02:.2f}")
    Console().print(table)
    Console().print(f"model: {which}")
    metrics = [Metric("goal: subgoal at 256 px", 100.0, "ms")]
    metrics += [
        Metric(f"warp imagine, {size} px", s * 1e3, "ms", "goal: subgoal at 256 px")
        for size, s in lat.items()
    ]
    write_json(args.json, "warp_foresight", metrics, model=which, repeats=args.repeats)


if __name__ == "__main__":
    main()
