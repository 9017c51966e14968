"""Reach benchmark: success rate and the judge's errors per task, for the shipped learned
editor, the oracle foresight
and the paper's two baselines, through the same machinery as ``i2s-flight mission``.

    .venv/bin/python benchmarks/reach.py                       # 5 tasks x 4 methods x 10 seeds
    .venv/bin/python benchmarks/reach.py --tasks red_cube --seeds 3 --methods oracle
    .venv/bin/python benchmarks/reach.py ... --json reach.json      # headline metrics too

One simulated agent process per task (``i2s-flight agent xarm --sim``), reset between
episodes; each episode is ``i2s_flight.app.fly.fly`` on ``reach_<task>.yaml`` connected to
it (``--connect``), with the method's foresight and controller. Prints a Markdown table:
success (3 cm / 0.03, no collision, judged right after imagine_servo), the mean linear and
rotation errors, and the mean wall time per episode.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.metrics import Metric, add_json_option, write_json  # noqa: E402
from i2s_flight.app.embedded_agent import EmbeddedAgent, agent_options  # noqa: E402
from i2s_flight.app.flier import FlyOptions  # noqa: E402
from i2s_flight.app.fly import fly  # noqa: E402
from mission_skills.schema import MISSIONS_DIR, load_mission  # noqa: E402

TASKS = ("red_cube", "charger", "window", "sorter_round", "stack_top")
#: method -> (foresight, controller): the paper's comparison.
METHODS: dict[str, tuple[str | None, str | None]] = {
    "reach_warp": (None, None),  # the mission's own: the shipped learned editor, RTVS
    "oracle": ("oracle", None),  # the privileged oracle (its default 6 cm / 0.15 rad steps)
    "final-image+rtvs": ("final-image", "rtvs"),
    "final-image+cam-axis": ("final-image", "cam-axis"),
}


@dataclass
class Episode:
    task: str
    method: str
    seed: int
    outcome: str
    lin_err_m: float
    rot_err: float
    wall_s: float
    exit_code: int


def run_episode(path: Path, endpoint: str, seed: int, method: str, out: Path) -> Episode:
    foresight, controller = METHODS[method]
    t0 = time.monotonic()
    code = fly(
        FlyOptions(
            path=path,
            connect=endpoint,
            seed=seed,
            foresight=foresight,
            controller=controller,
            out=out,
            live=False,
            plots=False,
            record=False,  # timed episodes: no flight.rrd (its worker shares the CPU)
        )
    )
    wall = time.monotonic() - t0
    summary: dict[str, Any] = json.loads(
        sorted(out.iterdir())[-1].joinpath("summary.json").read_text()
    )
    judge = summary.get("judge") or {}
    return Episode(
        task=str(summary.get("task")),
        method=method,
        seed=seed,
        outcome=str(summary.get("outcome")),
        lin_err_m=float(judge.get("lin_err_m", float("nan"))),
        rot_err=float(judge.get("rot_err", float("nan"))),
        wall_s=wall,
        exit_code=code,
    )


def run_task(task: str, methods: list[str], seeds: list[int], out: Path) -> list[Episode]:
    path = MISSIONS_DIR / f"reach_{task}.yaml"
    mission = load_mission(path)
    episodes = []
    with EmbeddedAgent(agent_options(mission, task, seeds[0])) as agent:  # type: ignore[arg-type]
        for method in methods:
            for seed in seeds:
                ep = run_episode(
                    path, agent.zenoh_endpoint, seed, method, out / task / method / str(seed)
                )
                print(
                    f"  {task:13s} {method:21s} seed {seed:2d}: {ep.outcome:9s} "
                    f"lin {100 * ep.lin_err_m:5.1f} cm rot {ep.rot_err:.3f}  {ep.wall_s:5.1f} s",
                    flush=True,
                )
                episodes.append(ep)
    return episodes


def table(episodes: list[Episode], methods: list[str], tasks: list[str]) -> str:
    rows = [
        "| task | method | success | mean lin err (cm) | mean rot err | wall/episode (s) |",
        "|---|---|---|---|---|---|",
    ]
    for task in tasks:
        for method in methods:
            eps = [e for e in episodes if e.task == task and e.method == method]
            if not eps:
                continue
            ok = sum(e.outcome == "reached" for e in eps)
            lin = statistics.fmean(e.lin_err_m for e in eps) * 100
            rot = statistics.fmean(e.rot_err for e in eps)
            wall = statistics.fmean(e.wall_s for e in eps)
            rows.append(
                f"| {task} | {method} | {ok}/{len(eps)} | {lin:.1f} | {rot:.3f} | {wall:.1f} |"
            )
    return "\n".join(rows)


def metrics(episodes: list[Episode], methods: list[str], tasks: list[str]) -> list[Metric]:
    out = []
    for task in tasks:
        for method in methods:
            eps = [e for e in episodes if e.task == task and e.method == method]
            if eps:
                ok = sum(e.outcome == "reached" for e in eps) / len(eps)
                wall = statistics.fmean(e.wall_s for e in eps)
                out += [
                    Metric(f"success, {task}, {method}", ok, "fraction"),
                    Metric(f"wall per episode, {task}, {method}", wall, "s"),
                ]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--tasks", nargs="+", default=list(TASKS), choices=TASKS)
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=list(METHODS))
    ap.add_argument("--seeds", type=int, default=10, help="seeds 0..N-1")
    ap.add_argument("--out", type=Path, default=None, help="run folders (default: a temp dir)")
    add_json_option(ap)
    args = ap.parse_args(argv)
    seeds = list(range(args.seeds))
    with tempfile.TemporaryDirectory(prefix="reach-bench-") as tmp:
        out = args.out or Path(tmp)
        episodes: list[Episode] = []
        for task in args.tasks:
            episodes += run_task(task, args.methods, seeds, out)
    print()
    print(table(episodes, args.methods, args.tasks))
    write_json(args.json, "reach", metrics(episodes, args.methods, args.tasks), seeds=args.seeds)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
