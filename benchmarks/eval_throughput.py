"""Evaluation throughput: how fast ``i2s-flight eval door`` flies held-out episodes here.

Runs a small real evaluation through the CLI in a child process (each episode in its own
process with its own embedded SITL in lockstep, exactly as a results run does), then
reads its records: per episode the wall time (``episodes/<method>/<seed>.json``,
``wall_s``) and the simulated time flown (the run folder's ``summary.json``, the SITL's
``t_s``). Prints per episode and in all: sim seconds flown per wall second of the
episodes, and episodes per minute of the whole command (start-up included).

    python benchmarks/eval_throughput.py [--seeds 1000000-1000001] [--method cam-axis]
        [--size 64] [--jobs 1] [--out DIR] [--json PATH]

``cam-axis`` is the cheapest method (no flow, no foresight model), so the figure is the
cost of the machinery: processes, SITL physics and rendering, MAVLink, Zenoh. The SITL
takes a free PX4 instance in ``$I2S_SITL_INSTANCES`` (default here 230-239, the
benchmarks' range).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.table import Table

if __package__ in (None, ""):  # run as a script: make ``benchmarks`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.metrics import Metric, add_json_option, write_json

INSTANCES_ENV, DEFAULT_INSTANCES = "I2S_SITL_INSTANCES", "230-239"
CLI = "from i2s_flight.app.cli import main; main()"


@dataclass(frozen=True)
class Flown:
    seed: int
    outcome: str
    wall_s: float
    sim_s: float


def eval_command(args: argparse.Namespace, out: Path) -> list[str]:
    return [
        sys.executable, "-c", CLI, "eval", "door", "--seeds", args.seeds,
        "--methods", args.method, "--size", str(args.size), "--jobs", str(args.jobs),
        "--out", str(out), "--no-plots",
    ]  # fmt: skip


def _sim_s(run_dir: Path) -> float:
    summary: dict[str, Any] = json.loads((run_dir / "summary.json").read_text())
    sitl = summary.get("sitl") or {}
    if "t_s" not in sitl:
        raise ValueError(f"{run_dir}/summary.json: no sitl.t_s (the SITL's sim time)")
    return float(sitl["t_s"]) - float(sitl.get("start_s") or 0.0)


def read_episodes(out: Path, method: str) -> list[Flown]:
    """Every episode record of ``method`` under the results folder ``out``."""
    folder = out / "episodes" / method
    files = sorted(folder.glob("*.json"))
    if not files:
        raise FileNotFoundError(f"{folder}: no episode records (did the evaluation run?)")
    flown = []
    for f in files:
        rec: dict[str, Any] = json.loads(f.read_text())
        if not rec.get("run_dir"):
            raise ValueError(f"{f}: no run_dir (episode error: {rec.get('error')!r})")
        flown.append(
            Flown(
                int(rec["seed"]), str(rec["outcome"]), float(rec["wall_s"]),
                _sim_s(Path(rec["run_dir"])),
            )
        )  # fmt: skip
    return flown


def metrics(flown: list[Flown], command_wall_s: float) -> list[Metric]:
    wall = sum(f.wall_s for f in flown)
    return [
        Metric("sim time flown", sum(f.sim_s for f in flown), "s", ref="episode wall time, sum"),
        Metric("episode wall time, sum", wall, "s"),
        Metric("episodes flown", float(len(flown)), "count", ref="eval command wall time"),
        Metric("eval command wall time", command_wall_s / 60.0, "min"),
        Metric("episodes crossed", float(sum(f.outcome == "crossed" for f in flown)), "count"),
    ]


def run_eval(args: argparse.Namespace, out: Path, console: Console) -> float:
    """The evaluation's wall time, s; its output goes to ``out``/eval.log."""
    cmd = eval_command(args, out)
    env = {**os.environ}
    env.setdefault(INSTANCES_ENV, DEFAULT_INSTANCES)
    print(f"$ {' '.join(cmd[3:])}  (log: {out / 'eval.log'})", flush=True)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with (out / "eval.log").open("w") as log:
        code = subprocess.run(
            cmd, stdout=log, stderr=subprocess.STDOUT, env=env, timeout=args.timeout_s
        ).returncode
    wall = time.perf_counter() - t0
    if code != 0:
        tail = (out / "eval.log").read_text().strip().splitlines()[-5:]
        raise RuntimeError(f"eval door exited {code}: " + " | ".join(tail))
    return wall


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", default="1000000-1000001", help="held-out world seeds (A-B)")
    p.add_argument("--method", default="cam-axis", help="one eval method")
    p.add_argument("--size", type=int, default=64, help="camera image size, px")
    p.add_argument("--jobs", type=int, default=1, help="episodes in parallel")
    p.add_argument("--out", type=Path, default=None, help="results folder (default: temporary)")
    p.add_argument("--timeout-s", type=float, default=900.0, help="limit for the evaluation")
    add_json_option(p)
    args = p.parse_args(argv)
    if "," in args.method:
        p.error(f"--method: one method, got {args.method!r}")
    console = Console()
    with tempfile.TemporaryDirectory(prefix="i2s-bench-eval-") as tmp:
        out = args.out or Path(tmp) / "eval"
        if (out / "episodes").exists():
            p.error(f"--out: {out} holds episodes already (the eval would resume, not fly)")
        command_wall_s = run_eval(args, out, console)
        flown = read_episodes(out, args.method)
    table = Table(
        title=f"eval door throughput: {args.method}, {args.size} px, --jobs {args.jobs}, "
        f"{os.cpu_count()} CPUs"
    )
    for col in ("seed", "outcome", "sim s", "wall s", "sim-s / wall-s"):
        table.add_column(col, justify="right")
    for f in flown:
        table.add_row(
            str(f.seed), f.outcome, f"{f.sim_s:.1f}", f"{f.wall_s:.1f}", f"{f.sim_s / f.wall_s:.2f}"
        )
    sim, wall = sum(f.sim_s for f in flown), sum(f.wall_s for f in flown)
    table.add_row("all", "", f"{sim:.1f}", f"{wall:.1f}", f"{sim / wall:.2f}", style="bold")
    console.print(table)
    console.print(
        f"{len(flown)} episodes in {command_wall_s:.1f} s of command wall time: "
        f"{len(flown) / (command_wall_s / 60.0):.2f} episodes/min"
    )
    write_json(
        args.json,
        "eval_throughput",
        metrics(flown, command_wall_s),
        method=args.method,
        size_px=args.size,
        jobs=args.jobs,
        seeds=args.seeds,
    )


if __name__ == "__main__":
    main()
