"""Subgoal quality of a trained ``ip2p`` model next to the oracle, on held-out scenes.

The oracle's subgoal for an observation is the view rendered one step further along the
expert path: exactly the dataset's target frame. So for each (input, target) pair of an
evaluation dataset (``i2s-flight dataset door --split eval``, world seeds >= 1,000,000,
never trained on) this generates a subgoal from the input through the real backend
(:class:`~i2s_flight.foresight.ip2p.IP2PForesight`) and prints, per frame index along
the path and overall:

- ``PE(gen, oracle)``: the photometric error ``sum((I - I*)^2) / (H W)`` between the
  generated subgoal and the oracle's (the target);
- ``PE(input, oracle)``: the same for the input itself (a model that copies its input);
- ``closer``: the fraction of pairs whose subgoal is closer to the oracle's than the
  input is (the model moved the view the right way);
- ``PE(gen, input)``: how far the subgoal moved away from the input.

    python benchmarks/foresight_quality.py --model runs/door9-64-small/model \
        --data data/door9-64-eval [--pairs 64] [--steps 20] [--grid grid.png] [--json PATH]
"""

from __future__ import annotations

import argparse
import asyncio
import statistics
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

if __package__ in (None, ""):  # run as a script: make ``benchmarks`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.metrics import Metric, add_json_option, write_json
from i2s_flight.datasets.format import ForesightDataset, encode_png
from i2s_flight.foresight import Observation
from i2s_flight.foresight.ip2p import IP2PForesight
from i2s_flight.servo.photometric import photometric_error
from i2s_flight.types import Frame, Intrinsics


def _pick(n_rows: int, n: int) -> list[int]:
    """``n`` row indices spread evenly over the dataset (every episode and frame index)."""
    if n >= n_rows:
        return list(range(n_rows))
    return sorted({int(round(i)) for i in np.linspace(0, n_rows - 1, n)})


async def _measure(
    args: argparse.Namespace, console: Console
) -> tuple[list[np.ndarray], list[tuple[float, float, float]]]:
    ds = ForesightDataset(args.data)
    if ds.manifest.split != "eval":
        console.print(
            f"[yellow]warning: {args.data} is a {ds.manifest.split!r} dataset; "
            "quality on training scenes says little[/]"
        )
    fs = IP2PForesight(
        args.model, steps=args.steps, seed=args.seed, torch_threads=args.threads, freeze_gc=False
    )
    rows = _pick(len(ds), args.pairs)
    per_index: dict[int, list[tuple[float, float, float]]] = defaultdict(list)
    grid: list[np.ndarray] = []
    t0 = time.monotonic()
    try:
        for n, i in enumerate(rows):
            s = ds[i]
            h, w = s.input_rgb.shape[:2]
            frame = Frame(rgb=s.input_rgb, stamp_s=0.0, intrinsics=Intrinsics.from_fov(w, h, 60.0))
            aux = tuple(
                Frame(rgb=s.aux_input_rgb[v], stamp_s=0.0, intrinsics=frame.intrinsics)
                for v in ds.aux_views
            )
            sub = await fs.imagine(Observation(frame, aux), s.prompt)
            gen = sub.rgb
            per_index[s.index].append(
                (
                    photometric_error(gen, s.target_rgb),
                    photometric_error(s.input_rgb, s.target_rgb),
                    photometric_error(gen, s.input_rgb),
                )
            )
            if len(grid) < 8:
                grid.append(np.concatenate([s.input_rgb, gen, s.target_rgb], axis=1))
            if not args.quiet:
                console.print(
                    f"  pair {n + 1}/{len(rows)} ({time.monotonic() - t0:.0f} s)", end="\r"
                )
    finally:
        await fs.close()
    console.print()
    table = Table(title=f"subgoal quality: {args.model} on {args.data} ({args.steps} steps)")
    for col in (
        "frame",
        "pairs",
        "PE(gen, oracle)",
        "PE(input, oracle)",
        "closer",
        "PE(gen, input)",
    ):
        table.add_column(col, justify="right")
    everything: list[tuple[float, float, float]] = []
    for k in sorted(per_index):
        vals = per_index[k]
        everything += vals
        table.add_row(str(k), *_cells(vals))
    table.add_row("all", *_cells(everything), style="bold")
    console.print(table)
    return grid, everything


def metrics(vals: list[tuple[float, float, float]]) -> list[Metric]:
    """Over all pairs; PE(gen, oracle) is compared with the copy-the-input baseline."""
    gen, inp, moved = (statistics.mean(v[k] for v in vals) for k in range(3))
    return [
        Metric("PE(gen, oracle)", gen, "PE", ref="PE(input, oracle)"),
        Metric("PE(input, oracle)", inp, "PE"),
        Metric("closer to the oracle than the input", closer_fraction(vals), "fraction"),
        Metric("PE(gen, input)", moved, "PE"),
    ]


def closer_fraction(vals: list[tuple[float, float, float]]) -> float:
    return sum(v[0] < v[1] for v in vals) / len(vals)


def _cells(vals: list[tuple[float, float, float]]) -> list[str]:
    gen = [v[0] for v in vals]
    inp = [v[1] for v in vals]
    moved = [v[2] for v in vals]
    closer = closer_fraction(vals)
    return [
        str(len(vals)),
        f"{statistics.mean(gen):.0f}",
        f"{statistics.mean(inp):.0f}",
        f"{closer:.0%}",
        f"{statistics.mean(moved):.0f}",
    ]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--model", required=True, help="model folder (OUT/model of train-foresight)")
    p.add_argument("--data", required=True, help="evaluation dataset folder (--split eval)")
    p.add_argument("--pairs", type=int, default=64, help="pairs, spread over the dataset")
    p.add_argument("--steps", type=int, default=20, help="denoising steps")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1, help="torch threads")
    p.add_argument("--grid", default="", help="write an input | generated | oracle PNG here")
    p.add_argument("--quiet", action="store_true")
    add_json_option(p)
    args = p.parse_args()
    if args.pairs < 1 or args.steps < 1:
        p.error(f"--pairs and --steps must be >= 1, got {args.pairs} and {args.steps}")
    console = Console()
    grid, everything = asyncio.run(_measure(args, console))
    write_json(
        args.json,
        "foresight_quality",
        metrics(everything),
        model=str(args.model),
        data=str(args.data),
        pairs=len(everything),
        steps=args.steps,
    )
    if args.grid and grid:
        Path(args.grid).write_bytes(encode_png(np.concatenate(grid, axis=0)))
        console.print(f"grid (input | generated | oracle): {args.grid}")


if __name__ == "__main__":
    main()
