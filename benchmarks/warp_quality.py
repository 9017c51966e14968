"""Held-out view quality of ``warp`` door models side by side, overall and where flights
went wrong.

For each ``--model`` on one held-out ``i2s-flight dataset door-poses`` folder (world seeds
>= 1,000,000): the subgoal's photometric error as a share of copying's (and the warp with
the true numbers, the editor's ceiling), the mean errors of the six numbers
(:func:`~i2s_flight.foresight.warp_train.evaluate_warp`), and two slices that the strict
shim's flights showed to matter (models/door_cross/README.md):

- ``near wall``: views whose true wall distance is under ``--near-m`` (0.7 m), nearer than
  any view of the generator's version 1; the wall-distance error and the error of the
  step along the camera axis (there the answer is "back off");
- ``big turn``: views whose true heading change exceeds ``--turn-deg`` (8 deg); the error
  of the predicted turn.

    python benchmarks/warp_quality.py --data data/door-poses-64-eval \
        --model models/door_cross [--model OTHER ...] [--json PATH]
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.table import Table

if __package__ in (None, ""):  # run as a script: make ``benchmarks`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.metrics import Metric, add_json_option, write_json

SHIPPED = Path(__file__).resolve().parents[1] / "models" / "door_cross"


def measure(
    model_dir: Path, data: Path, near_m: float = 0.7, turn_deg: float = 8.0
) -> dict[str, Any]:
    """The figures of one model on one held-out folder (module docstring)."""
    from i2s_flight.datasets.poses import load_door_poses
    from i2s_flight.foresight.warp_model import load_warp_model
    from i2s_flight.foresight.warp_train import evaluate_warp, predict

    model = load_warp_model(model_dir)  # in eval mode
    q = evaluate_warp(model, data)
    ds = load_door_poses(data)
    truth, pred = ds["targets"].astype(np.float64), predict(model, ds["images"])
    near = truth[:, 5] < near_m
    turn = np.abs(np.degrees(truth[:, 3])) > turn_deg

    def mean(a: np.ndarray) -> float:
        return float(a.mean()) if a.size else math.nan

    return {
        "pairs": q["pairs"],
        "of_copy": q["warp_model"]["of_copy"],
        "ceiling_of_copy": q["warp_true"]["of_copy"],
        **{f"err_{k}": v for k, v in q["abs_error"].items()},
        "near_wall_views": int(near.sum()),
        "near_wall_distance_err_m": mean(np.abs(pred[near, 5] - truth[near, 5])),
        "near_wall_forward_err_m": mean(np.abs(pred[near, 2] - truth[near, 2])),
        "big_turn_views": int(turn.sum()),
        "big_turn_err_deg": mean(np.degrees(np.abs(pred[turn, 3] - truth[turn, 3]))),
    }


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--data", type=Path, required=True, help="a held-out door-poses folder")
    ap.add_argument("--model", type=Path, action="append", help="a warp model folder (repeat)")
    ap.add_argument("--near-m", type=float, default=0.7)
    ap.add_argument("--turn-deg", type=float, default=8.0)
    add_json_option(ap)
    args = ap.parse_args()
    import torch

    torch.set_num_threads(1)  # here, not in measure(): a caller's process keeps its threads
    models = args.model or [SHIPPED]
    for path in (args.data / "manifest.json", *(m / "config.json" for m in models)):
        if not path.is_file():
            print(f"warp_quality: {path} not found", file=sys.stderr)
            raise SystemExit(2)
    rows: dict[str, dict[str, Any]] = {}
    for m in models:
        try:
            rows[str(m)] = measure(m, args.data, args.near_m, args.turn_deg)
        except ValueError as e:  # a training set, another dataset kind, a reach model
            print(f"warp_quality: {m}: {e}", file=sys.stderr)
            raise SystemExit(2) from None
    first = next(iter(rows.values()))
    table = Table(
        title=f"warp door models on {args.data} ({first['pairs']} held-out views; "
        f"near wall < {args.near_m} m: {first['near_wall_views']}, "
        f"turn > {args.turn_deg} deg: {first['big_turn_views']})"
    )
    cols = ("model", "PE / copy", "ceiling", "step err m", "turn err deg", "wall err m",
            "near: wall err m", "near: step err m", "big turn: err deg")  # fmt: skip
    for col in cols:
        table.add_column(col, justify="left" if col == "model" else "right")
    for name, r in rows.items():
        table.add_row(
            name, f"{r['of_copy']:.3f}", f"{r['ceiling_of_copy']:.3f}",
            f"{r['err_translation_m']:.3f}", f"{r['err_dyaw_deg']:.2f}",
            f"{r['err_wall_distance_m']:.3f}", f"{r['near_wall_distance_err_m']:.3f}",
            f"{r['near_wall_forward_err_m']:.3f}", f"{r['big_turn_err_deg']:.2f}",
        )  # fmt: skip
    Console().print(table)
    metrics = []
    for name, r in rows.items():
        metrics += [
            Metric(f"{name} PE of copying", r["of_copy"], "ratio"),
            Metric(f"{name} near-wall distance error", r["near_wall_distance_err_m"], "m"),
            Metric(f"{name} big-turn error", r["big_turn_err_deg"], "deg"),
        ]
    write_json(args.json, "warp_quality", metrics, data=str(args.data), rows=rows)


if __name__ == "__main__":
    main()
