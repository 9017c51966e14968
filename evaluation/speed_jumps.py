"""How often the servo's command jumps: the change of the commanded velocity between two
consecutive control steps of one subgoal, over every flight log under the given folders
(an eval ``--out`` folder, a run folder, ...). docs/servo.md's move-suppression table.

    python -m evaluation.speed_jumps OUT [OUT ...] [--over 0.1]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from i2s_flight.app.flightlog import read_log


def command_changes_m_s(log: Path) -> list[float]:
    """|v_k - v_k-1| (m/s) for consecutive ``servo`` records of the same subgoal."""
    servo = read_log(log, kinds=("servo",))
    return [
        float(np.linalg.norm(np.subtract(b["v_m_s"], a["v_m_s"])))
        for a, b in zip(servo, servo[1:], strict=False)  # pairs of neighbours
        if a.get("subgoal") == b.get("subgoal")
    ]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument("--over", type=float, default=0.1, help="the jump to count, m/s")
    args = ap.parse_args(argv)
    for folder in args.folders:
        logs = sorted(folder.rglob("flight.jsonl"))
        if not logs:
            print(f"speed_jumps: no flight.jsonl under {folder}", file=sys.stderr)
            return 2
        d = np.array([x for log in logs for x in command_changes_m_s(log)])
        if d.size == 0:
            print(f"{folder}: {len(logs)} flights, no servo steps")
            continue
        print(
            f"{folder}: {len(logs)} flights, {d.size} steps; change median {np.median(d):.3f}, "
            f"p95 {np.percentile(d, 95):.3f}, max {d.max():.3f} m/s; "
            f"{100 * float((d > args.over).mean()):.1f}% over {args.over} m/s"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
