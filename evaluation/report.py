"""A results folder from episode records: Table I (Markdown), every episode (JSON), plots.

``OUT/table.md``     success rate with its 95% Wilson interval, collisions, time to cross
``OUT/results.json`` the summary rows and every episode record
``OUT/plots/``       success by method; photometric error and speeds per step on one scene
With learned models trained on several ``n``, the n ablation too (:mod:`.ablation`).

Nothing here depends on wall time, so the same episodes give the same files.
"""

from __future__ import annotations

import json
import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from evaluation.episodes import EpisodeRecord
from evaluation.stats import tally


@dataclass(frozen=True)
class MethodRow:
    method: str
    spec: str
    episodes: int
    successes: int
    ci_low: float
    ci_high: float
    collisions: int
    crashed: int  # the episode itself failed to run (error, timeout)
    mean_time_to_cross_s: float | None
    mean_subgoals: float | None

    @property
    def rate(self) -> float:
        return self.successes / self.episodes if self.episodes else math.nan


def summarise(records: Sequence[EpisodeRecord], specs: dict[str, str]) -> list[MethodRow]:
    rows = []
    for key, spec in specs.items():
        recs = [r for r in records if r.method == key]
        if not recs:
            continue
        ok = [r for r in recs if r.success]
        times = [r.time_to_cross_s for r in ok if r.time_to_cross_s is not None]
        subgoals = [r.subgoals for r in recs if r.subgoals is not None]
        rows.append(
            MethodRow(
                method=key,
                spec=spec,
                **tally(recs),
                mean_time_to_cross_s=statistics.mean(times) if times else None,
                mean_subgoals=statistics.mean(subgoals) if subgoals else None,
            )
        )
    return rows


def fmt_value(x: float | None, digits: int = 1) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def markdown_table(rows: Sequence[MethodRow], seeds: Sequence[int]) -> str:
    seed_text = f"{min(seeds)}-{max(seeds)}" if seeds else "-"
    lines = [
        f"Door crossing, {len(seeds)} held-out scenes (world seeds {seed_text}).",
        "",
        "| method | success | 95% CI | collisions | crashed | time to cross (s, sim) | subgoals |",
        "|--------|---------|--------|------------|---------|------------------------|----------|",
    ]
    for r in rows:
        lines.append(
            f"| {r.spec} | {r.successes}/{r.episodes} ({r.rate:.0%}) | "
            f"{r.ci_low:.2f}-{r.ci_high:.2f} | {r.collisions} | {r.crashed} | "
            f"{fmt_value(r.mean_time_to_cross_s)} | {fmt_value(r.mean_subgoals)} |"
        )
    return "\n".join(lines) + "\n"


def write_results(
    out: Path,
    records: Sequence[EpisodeRecord],
    specs: dict[str, str],
    seeds: Sequence[int],
    plot_seed: int | None = None,
    plots: bool = True,
) -> list[MethodRow]:
    from evaluation.ablation import report_ablation  # the n ablation (Fig. 3b), if any

    rows = summarise(records, specs)
    ablation, ablation_md = report_ablation(records, specs)
    table = markdown_table(rows, seeds) + (f"\n{ablation_md}" if ablation_md else "")
    (out / "table.md").write_text(table, encoding="utf-8")
    data: dict[str, Any] = {
        "seeds": list(seeds),
        "methods": specs,
        "summary": [{**r.__dict__, "rate": r.rate} for r in rows],
        "episodes": [r.to_json() for r in records],
    }
    if ablation is not None:
        data["ablation_n"] = ablation.to_json()
    (out / "results.json").write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    if plots:
        from evaluation.plots import plot_results

        plot_results(
            out / "plots", rows, records, specs, plot_seed if plot_seed is not None else min(seeds)
        )
        if ablation is not None:
            ablation.plot(out / "plots")
    return rows
