"""A reach results folder from episode records: the table, every episode, the plot.

``OUT/table.md``     per (task, method) and per method over all tasks: success with its
                     95% Wilson interval, collisions, runs that failed to run, the judge's
                     mean translation error (cm) and rotation error (quaternion-difference
                     norm and degrees), the mean servo time of the successes
``OUT/results.json`` the rows, the tasks, the seeds and every episode record
``OUT/plots/``       success by task and method

Errors are means over the episodes the judge saw (a run that crashed before the
verdict has none); times are over successes, as in the door table. Nothing here depends
on wall time, so the same episodes give the same files.
"""

from __future__ import annotations

import json
import math
import statistics
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from evaluation.reach_episodes import ReachRecord
from evaluation.report import fmt_value
from evaluation.stats import tally

ALL_TASKS = "all"  # the task column of a method's overall row


@dataclass(frozen=True)
class ReachRow:
    task: str  # a task, or ALL_TASKS
    method: str
    spec: str
    episodes: int
    successes: int
    ci_low: float
    ci_high: float
    collisions: int
    crashed: int  # the episode itself failed to run (error, timeout)
    judged: int  # episodes with the judge's errors
    mean_lin_err_cm: float | None
    mean_rot_err: float | None
    mean_rot_err_deg: float | None
    mean_servo_time_s: float | None

    @property
    def rate(self) -> float:
        return self.successes / self.episodes if self.episodes else math.nan


def _mean(xs: Sequence[float | None], scale: float = 1.0) -> float | None:
    vals = [scale * x for x in xs if x is not None]
    return statistics.fmean(vals) if vals else None


def _row(task: str, key: str, spec: str, recs: Sequence[ReachRecord]) -> ReachRow:
    ok = [r for r in recs if r.success]
    return ReachRow(
        task=task,
        method=key,
        spec=spec,
        **tally(recs),
        judged=sum(r.lin_err_m is not None for r in recs),
        mean_lin_err_cm=_mean([r.lin_err_m for r in recs], 100.0),
        mean_rot_err=_mean([r.rot_err for r in recs]),
        mean_rot_err_deg=_mean([r.rot_err_deg for r in recs]),
        mean_servo_time_s=_mean([r.servo_time_s for r in ok]),
    )


def summarise_reach(
    records: Sequence[ReachRecord], specs: dict[str, str], tasks: Sequence[str]
) -> list[ReachRow]:
    """Rows per task (methods in ``specs`` order), then one overall row per method."""
    rows = []
    for task in tasks:
        for key, spec in specs.items():
            recs = [r for r in records if r.task == task and r.method == key]
            if recs:
                rows.append(_row(task, key, spec, recs))
    for key, spec in specs.items():
        recs = [r for r in records if r.method == key and r.task in tasks]
        if recs:
            rows.append(_row(ALL_TASKS, key, spec, recs))
    return rows


def reach_table(rows: Sequence[ReachRow], seeds: Sequence[int], tasks: Sequence[str]) -> str:
    seed_text = f"{min(seeds)}-{max(seeds)}" if seeds else "-"
    lines = [
        f"Reach, {len(tasks)} task(s) x {len(seeds)} held-out scenes (world seeds {seed_text}); "
        "success: within 3 cm and 0.03 of the pre-grasp pose right after imagine_servo, "
        "no collision.",
        "",
        "| task | method | success | 95% CI | collisions | crashed | "
        "translation error (cm) | rotation error (quat) | rotation error (deg) | "
        "servo time (s, sim) |",
        "|------|--------|---------|--------|------------|---------|"
        "------------------------|-----------------------|----------------------|"
        "---------------------|",
    ]
    for r in rows:
        task = f"**{r.task}**" if r.task == ALL_TASKS else r.task
        lines.append(
            f"| {task} | {r.spec} | {r.successes}/{r.episodes} ({r.rate:.0%}) | "
            f"{r.ci_low:.2f}-{r.ci_high:.2f} | {r.collisions} | {r.crashed} | "
            f"{fmt_value(r.mean_lin_err_cm)} | {fmt_value(r.mean_rot_err, 3)} | "
            f"{fmt_value(r.mean_rot_err_deg)} | {fmt_value(r.mean_servo_time_s)} |"
        )
    lines += [
        "",
        "Errors: means over the episodes the judge saw (all but crashed ones); servo time: "
        "mean over the successes.",
    ]
    return "\n".join(lines) + "\n"


def write_reach_results(
    out: Path,
    records: Sequence[ReachRecord],
    specs: dict[str, str],
    seeds: Sequence[int],
    tasks: Sequence[str],
    plots: bool = True,
) -> list[ReachRow]:
    rows = summarise_reach(records, specs, tasks)
    (out / "table.md").write_text(reach_table(rows, seeds, tasks), encoding="utf-8")
    data: dict[str, Any] = {
        "seeds": list(seeds),
        "tasks": list(tasks),
        "methods": specs,
        "summary": [{**asdict(r), "rate": r.rate} for r in rows],
        "episodes": [r.to_json() for r in records],
    }
    (out / "results.json").write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    if plots:
        from evaluation.plots import plot_reach_success

        plot_reach_success(out / "plots", rows, specs, tasks)
    return rows
