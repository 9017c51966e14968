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

from evaluation.episodes import EpisodeRecord, servo_figures, servo_log_records
from evaluation.stats import tally
from i2s_flight.servo.metrics import ServoSummary, SubgoalServo
from i2s_flight.servo.metrics import summarise as summarise_servo

#: The schema's default, for records written before they kept the mission's eps_phi.
DEFAULT_EPS_PHI = 650.0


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
    servo: ServoSummary | None = None  # the subgoals' convergence (issue 15)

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
        flights = [f for f in (record_servo(r) for r in recs) if f]
        rows.append(
            MethodRow(
                method=key,
                spec=spec,
                **tally(recs),
                mean_time_to_cross_s=statistics.mean(times) if times else None,
                mean_subgoals=statistics.mean(subgoals) if subgoals else None,
                servo=summarise_servo(flights) if flights else None,
            )
        )
    return rows


def record_servo(rec: EpisodeRecord) -> list[SubgoalServo]:
    """An episode's per-subgoal figures: from its record, or for a record written before
    they were kept, from its run's flight log where that is still on disk."""
    eps_phi = rec.eps_phi if rec.eps_phi is not None else DEFAULT_EPS_PHI
    if rec.servo:
        return [SubgoalServo.from_json(d) for d in rec.servo]
    if rec.run_dir and (Path(rec.run_dir) / "flight.jsonl").is_file():
        return servo_figures(servo_log_records(Path(rec.run_dir) / "flight.jsonl"), eps_phi)
    return []


def _row_json(r: MethodRow) -> dict[str, Any]:
    d = {**r.__dict__, "rate": r.rate}
    d["servo"] = r.servo.to_json() if r.servo is not None else None
    return d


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
    servo = [r for r in rows if r.servo is not None and r.servo.subgoals]
    if servo:
        lines += [
            "",
            "Servo convergence per subgoal (all episodes; eps_phi from the mission; speed jump:",
            "the commanded velocity between two control steps, before the governor's slew):",
            "",
            "| method | subgoals | reached eps_phi | final PE (median) | rise/fall (median) "
            "| max speed jump (m/s) | servo time per flight (s, sim) |",
            "|--------|----------|-----------------|-------------------|--------------------"
            "|----------------------|--------------------------------|",
        ]
        for r in servo:
            s = r.servo
            assert s is not None
            lines.append(
                f"| {r.spec} | {s.subgoals} | {s.reached_share:.0%} | {s.median_final_pe:.0f} | "
                f"{s.median_rise_fall:.2f} | {s.max_speed_jump_m_s:.2f} | {s.mean_servo_s:.1f} |"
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
        "summary": [_row_json(r) for r in rows],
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


def rewrite_table(folder: Path) -> bool:
    """Rewrite a door folder's ``table.md`` and ``results.json`` from its episode records with
    today's report (e.g. the servo figures, read from the runs' flight logs where a record
    predates them); plots are left as they are. False for a folder that is not a door
    evaluation's."""
    try:
        data = json.loads((folder / "results.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return False
    if data.get("tasks") or "episodes" not in data or "methods" not in data:
        return False  # a reach evaluation (its own report) or not a results folder
    records = [EpisodeRecord.from_json(e) for e in data["episodes"]]
    write_results(folder, records, dict(data["methods"]), list(data.get("seeds", [])), plots=False)
    return True
