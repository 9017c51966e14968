"""Subgoal latency of the ``warp`` foresights (the shipped door and reach models) on one
CPU core.

The real backend (:class:`~i2s_flight.foresight.warp.WarpForesight`, one torch thread)
imagines subgoals from rendered-size frames at 64, 128 and 256 px; the median
``imagine()`` latency over ``--repeats`` calls per size after one warm-up call, against
the issue's goal of 100 ms at 256 px and the 50 Hz setpoint period (the stream never
waits on it: the work runs in the backend's thread). The model is ``--model`` (default:
the shipped ``models/door_cross``; a random one of the same config where it is missing,
which costs the same); the reach rows are the shipped ``models/reach`` (``reach_warp``:
the wrist frame, the overhead frame beside it and the arm's wrist-camera pose), a random
model of its config where it is missing.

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
SHIPPED_REACH = Path(__file__).resolve().parents[1] / "models" / "reach"
SIZES = (64, 128, 256)


async def _latencies(model_dir: Path, repeats: int, reach: bool = False) -> dict[int, float]:
    from i2s_flight.foresight.base import Observation
    from i2s_flight.foresight.reach_warp import ReachWarpForesight
    from i2s_flight.foresight.warp import WarpForesight
    from i2s_flight.types import Frame, Intrinsics

    fs = (ReachWarpForesight if reach else WarpForesight)(model_dir, torch_threads=1)
    await fs.load()
    rng = np.random.default_rng(0)
    out = {}
    for size in SIZES:
        K = Intrinsics.from_fov(size, size, 60.0)
        frames = [
            Frame(rng.integers(0, 255, (size, size, 3), dtype=np.uint8), 0.0, K, 0)
            for _ in range(2)
        ]
        T = np.eye(4)
        T[:3, 3] = (0.4, 0.0, 0.3)  # an arm's wrist camera, for models that read its pose
        obs = (
            Observation(frames[0], (frames[1],), camera_pose=T) if reach else Observation(frames[0])
        )
        await fs.imagine(obs, fs.prompts[0])
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            await fs.imagine(obs, fs.prompts[0])
            times.append(time.perf_counter() - t0)
        out[size] = statistics.median(times)
    await fs.close()
    return out


def _reach_model(tmp: Path) -> tuple[Path, str]:
    if (SHIPPED_REACH / "config.json").is_file():
        return SHIPPED_REACH, str(SHIPPED_REACH)
    from i2s_flight.foresight.reach_geometry import PARAM_NAMES, POSE_INPUTS
    from i2s_flight.foresight.warp_model import (
        REACH_MODEL_KIND,
        WarpNet,
        WarpNetConfig,
        save_warp_model,
    )

    cfg = WarpNetConfig(
        prompts=("reach",), target_mean=(0.0,) * 7, target_std=(1.0,) * 7,
        kind=REACH_MODEL_KIND, params=PARAM_NAMES, views=2, pose_inputs=POSE_INPUTS,
    )  # fmt: skip
    return save_warp_model(WarpNet(cfg), tmp / "reach"), "a random model of the reach config"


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
        reach_model, reach_which = _reach_model(Path(tmp))
        lat_reach = asyncio.run(_latencies(reach_model, args.repeats, reach=True))
    table = Table(title=f"warp foresights: imagine() latency, median of {args.repeats}, 1 thread")
    for col in ("backend", "size", "latency ms", "/ 100 ms goal", "/ 20 ms (50 Hz period)"):
        table.add_column(col, justify="right")
    for name, rows in (("warp", lat), ("reach_warp", lat_reach)):
        for size, s in rows.items():
            table.add_row(name, f"{size} px", f"{s * 1e3:.1f}", f"{s / 0.1:.2f}", f"{s / 0.02:.2f}")
    Console().print(table)
    Console().print(f"models: warp {which}; reach_warp {reach_which}")
    metrics = [Metric("goal: subgoal at 256 px", 100.0, "ms")]
    metrics += [
        Metric(f"{name} imagine, {size} px", s * 1e3, "ms", "goal: subgoal at 256 px")
        for name, rows in (("warp", lat), ("reach_warp", lat_reach))
        for size, s in rows.items()
    ]
    write_json(
        args.json, "warp_foresight", metrics, model=which, reach_model=reach_which,
        repeats=args.repeats,
    )  # fmt: skip


if __name__ == "__main__":
    main()
