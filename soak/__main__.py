"""``python -m soak --minutes 10 --seed 0 [--out DIR]``: the soak flight, then its report.

``python -m soak --check DIR`` checks the logs of an earlier soak again. Exit status: 0
when every invariant holds, 1 when one fails, 2 on bad arguments.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys
from datetime import datetime
from pathlib import Path

from soak.check import check_folder, write_report


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m soak",
        description="Repeated imagine-servo door missions in the lockstep SITL with random "
        "faults (camera drop-outs, foresight delays, MAVLink cuts, loss, reordering), then "
        "the invariants checked from the logs.",
    )
    p.add_argument("--minutes", type=float, default=10.0, help="wall minutes of missions (10)")
    p.add_argument("--seed", type=int, default=0, help="world and fault schedule seed (0)")
    p.add_argument(
        "--out", type=Path, default=None, help="output folder (runs/soak/<time>_seed<N>)"
    )
    p.add_argument(
        "--size", type=int, default=64, help="camera pixels, square: 64, 128 or 256 (64)"
    )
    p.add_argument("--rss-period-s", type=float, default=5.0, help="RSS sample period (5 s)")
    p.add_argument(
        "--max-rss-slope",
        type=float,
        default=1.0,
        help="memory-flat bound: RSS slope over the second half, MB/min (1.0)",
    )
    p.add_argument("--check", type=Path, default=None, metavar="DIR", help="only check DIR")
    return p


def main(argv: list[str] | None = None) -> int:
    from soak.runner import Soak, SoakOptions

    args = _parser().parse_args(argv)
    if args.check is not None:
        if not (args.check / "soak.jsonl").is_file():
            print(f"--check: no soak.jsonl in {args.check}", file=sys.stderr)
            return 2
        out = args.check
    else:
        out = args.out or Path("runs/soak") / f"{datetime.now():%Y%m%d-%H%M%S}_seed{args.seed}"
        try:
            opts = SoakOptions(
                minutes=args.minutes,
                seed=args.seed,
                out=out,
                size=args.size,
                rss_period_s=args.rss_period_s,
                max_rss_slope_mb_min=args.max_rss_slope,
            )
        except ValueError as e:
            print(f"python -m soak: {e}", file=sys.stderr)
            return 2
        out.mkdir(parents=True, exist_ok=True)
        logging.basicConfig(
            filename=out / "app.log",
            level=logging.INFO,
            format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        )
        try:
            asyncio.run(Soak(opts, lambda line: print(line, flush=True)).run())
        except KeyboardInterrupt:
            print("python -m soak: interrupted; checking what was logged", flush=True)
    results = check_folder(out, max_rss_slope_mb_min=args.max_rss_slope)
    text = write_report(out, results)
    print(text, flush=True)
    return 0 if all(r.ok for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
