"""Closed-loop convergence of every controller on the kinematic camera in the SITL door world.

From the same 20 random start offsets around a goal view 2 m in front of the door (seeded),
each controller servos until PE < 650 (the authors' PyBullet stop), 150 steps of 0.1 s, or
no progress for 40 steps. Two carriers:

- ``camera6``: a free camera, offsets up to 0.5 m and 15 deg about any axis;
- ``multirotor4``: a level multirotor (body translation + yaw up to 15 deg); RTVS solves in
  the 4 DoF, controllers that only give a camera twist are projected on them (least squares).

Rows ``+phase`` give IBVS/LM the phase-correlation pre-aligned target flow that RTVS uses by
default (``i2s_flight.servo.prealign``), so the law and the flow aid can be told apart.

    python benchmarks/closed_loop.py [--size 128] [--episodes 20] [--only rtvs,lm] [--dof camera6]
        [--json PATH]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make ``tests`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
from rich.console import Console
from rich.table import Table

from benchmarks.metrics import Metric, add_json_option, write_json
from i2s_flight.flow.dis import DISFlow
from i2s_flight.servo.prealign import PhaseAlignedFlow
from sitl.kinematic_sim import PE_THRESHOLD, TrialSpec, door_scene, run_trials


def configurations() -> list[tuple[str, str, dict[str, object]]]:
    """(label, registered name, options); the classical laws capped at RTVS' 0.5 m/s."""
    cap: dict[str, object] = {"max_speed_m_s": 0.5}
    return [
        ("rtvs", "rtvs", {}),
        ("rtvs (true depth)", "rtvs", {"depth": "true"}),
        ("ibvs", "ibvs", dict(cap)),
        ("ibvs +phase", "ibvs", {**cap, "flow": PhaseAlignedFlow(DISFlow("medium"))}),
        ("lm", "lm", dict(cap)),
        ("lm +phase", "lm", {**cap, "flow": PhaseAlignedFlow(DISFlow("medium"))}),
        ("photometric", "photometric", dict(cap)),
        ("cam-axis", "cam-axis", {}),
    ]


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=128, help="image side in pixels")
    ap.add_argument("--episodes", type=int, default=20)
    ap.add_argument("--world-seed", type=int, default=0)
    ap.add_argument("--only", default="", help="comma-separated labels to run (default: all)")
    ap.add_argument("--dof", default="camera6,multirotor4")
    add_json_option(ap)
    args = ap.parse_args(argv)
    metrics: list[Metric] = []

    only = {s.strip() for s in args.only.split(",") if s.strip()}
    scene = door_scene(seed=args.world_seed, size=args.size, standoff_m=2.0)
    table = Table(
        title=f"Closed loop, door world seed {args.world_seed}, {args.size}x{args.size}, "
        f"{args.episodes} starts, PE < {PE_THRESHOLD:g}"
    )
    for col in ("controller", "carrier", "converged", "median steps", "final err (cm / deg)",
                "median step ms", "wall s"):  # fmt: skip
        table.add_column(col, justify="left" if col in ("controller", "carrier") else "right")
    try:
        for dof in args.dof.split(","):
            spec = TrialSpec(dof=dof, n_episodes=args.episodes)
            for label, name, kw in configurations():
                if only and label not in only and name not in only:
                    continue
                t0 = time.perf_counter()
                results, mode = run_trials(scene, name, spec, **kw)
                ok = [r for r in results if r.converged]
                steps = f"{np.median([r.steps for r in ok]):.0f}" if ok else "-"
                err = (
                    f"{100 * np.median([r.trans_err_m for r in ok]):.1f} / "
                    f"{np.median([r.rot_err_deg for r in ok]):.2f}"
                    if ok
                    else "-"
                )
                step_ms = 1e3 * float(np.median([t for r in results for t in r.step_time_s]))
                carrier = dof if dof == "camera6" else f"{dof} ({mode})"
                row = (label, carrier, f"{len(ok)}/{len(results)}", steps, err, f"{step_ms:.1f}",
                       f"{time.perf_counter() - t0:.0f}")  # fmt: skip
                table.add_row(*row)
                metrics += [
                    Metric(f"converged, {label}, {dof}", len(ok) / len(results), "fraction"),
                    Metric(f"median step, {label}, {dof}", step_ms, "ms"),
                ]
                print("  ".join(row), flush=True)  # progress: the table comes at the end
    finally:
        scene.close()
    Console(width=150).print(table)
    write_json(
        args.json, "closed_loop", metrics, size_px=args.size, episodes=args.episodes, dof=args.dof
    )


if __name__ == "__main__":
    main()
