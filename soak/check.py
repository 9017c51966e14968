"""Load a soak folder's logs, run every invariant, print the report table.

1. ``soak.jsonl``: the missions (start, end, run folder), the injected faults (start and
   end records paired by id) and the RSS samples.
2. Each mission's ``flight.jsonl``; its ``soak: mission`` event carries the limits and the
   runtime's camera limit.
3. ``gcs.jsonl``: the ground station's records; ``COM_OF_LOSS_T`` from its ``param``.
4. The checks of :mod:`soak.invariants`; ``report.txt`` and ``report.json`` next to them.
"""

from __future__ import annotations

import json
import math
from dataclasses import asdict
from pathlib import Path
from typing import Any

from i2s_flight.app.flightlog import LOG_NAME, read_log
from soak.invariants import (
    FaultWindow,
    InvariantResult,
    MissionLog,
    check_failsafes,
    check_hold_after_fault,
    check_hold_during_dropout,
    check_memory,
    check_mission_ends,
    check_setpoint_limits,
    check_silent_after_link_lost,
)
from soak.jsonl import read_jsonl
from soak.view import SETTLE_S

DEFAULT_LOSS_TIMEOUT_S = 1.0  # PX4's COM_OF_LOSS_T default, if the monitor never read it


def _num(x: Any) -> float:
    return float(x) if isinstance(x, (int, float)) else math.nan


def load_faults(soak: list[dict[str, Any]]) -> list[FaultWindow]:
    starts = {r["fault_id"]: r for r in soak if r.get("kind") == "fault_start"}
    ends = {r["fault_id"]: r for r in soak if r.get("kind") == "fault_end"}
    out = []
    for fid, s in sorted(starts.items()):
        e = ends.get(fid, {})
        params = {
            k: v
            for k, v in s.items()
            if k not in ("kind", "wall_s", "sim_s", "fault_id", "fault", "mission")
        }
        out.append(
            FaultWindow(
                fault_id=int(fid),
                kind=str(s["fault"]),
                mission=int(s["mission"]),
                start_wall=float(s["wall_s"]),
                end_wall=float(e.get("wall_s", math.inf)),
                start_sim=_num(s.get("sim_s")),
                end_sim=_num(e.get("sim_s")),
                params=params,
            )
        )
    return out


def load_missions(soak: list[dict[str, Any]]) -> list[MissionLog]:
    ends = {r["mission"]: r for r in soak if r.get("kind") == "mission_end"}
    out = []
    for s in (r for r in soak if r.get("kind") == "mission_start"):
        path = Path(s["run_dir"]) / LOG_NAME
        records = read_log(path) if path.is_file() else []
        info = next(
            (
                r
                for r in records
                if r.get("kind") == "event" and r.get("message") == "soak: mission"
            ),
            {},
        )
        end = ends.get(s["mission"], {})
        out.append(
            MissionLog(
                index=int(s["mission"]),
                records=records,
                limits=dict(info.get("limits") or {}),
                camera_stale_s=float(info.get("camera_stale_s", 1.0)),
                t_start_wall=_num(end.get("t_start_wall", s["wall_s"])),
                t_end_wall=_num(end.get("t_end_wall")),
                outcome=str(end.get("outcome", "unfinished")),
            )
        )
    return out


MIN_IDLE_SAMPLES = 8


def check_folder(folder: Path, max_rss_slope_mb_min: float = 1.0) -> list[InvariantResult]:
    soak = read_jsonl(folder / "soak.jsonl")
    gcs_path = folder / "gcs.jsonl"
    gcs = read_jsonl(gcs_path) if gcs_path.is_file() else []
    missions = load_missions(soak)
    faults = load_faults(soak)
    rss = [r for r in soak if r.get("kind") in ("rss", "rss_idle")]
    # The app is judged between missions (what it retains), once there are enough of them;
    # the samples every few seconds include a flight's working set and a heap's free pages.
    idle = sum(1 for r in rss if r.get("kind") == "rss_idle" and r.get("app_mb") is not None)
    app_kind = "rss_idle" if idle >= MIN_IDLE_SAMPLES else "rss"
    loss = next(
        (
            float(r["value"])
            for r in gcs
            if r.get("kind") == "param" and r.get("name", "COM_OF_LOSS_T") == "COM_OF_LOSS_T"
        ),
        DEFAULT_LOSS_TIMEOUT_S,
    )
    return [
        check_setpoint_limits(missions),
        check_hold_after_fault(missions),
        check_hold_during_dropout(missions, faults),
        check_silent_after_link_lost(missions),
        check_failsafes(gcs, faults, missions, loss),
        check_memory(rss, "app", max_rss_slope_mb_min, kind=app_kind),
        check_memory(rss, "shim", max_rss_slope_mb_min),
        check_mission_ends(missions, gcs, SETTLE_S),
    ]


def summary_lines(folder: Path) -> list[str]:
    """What the soak did: missions by outcome, faults by kind, how long."""
    soak = read_jsonl(folder / "soak.jsonl")
    ends = [r for r in soak if r.get("kind") == "mission_end"]
    outcomes: dict[str, int] = {}
    for r in ends:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
    kinds: dict[str, int] = {}
    for f in load_faults(soak):
        kinds[f.kind] = kinds.get(f.kind, 0) + 1
    walls = [float(r["wall_s"]) for r in soak if "wall_s" in r]
    sims = [float(r["sim_s"]) for r in soak if isinstance(r.get("sim_s"), (int, float))]
    span = (max(walls) - min(walls)) / 60.0 if walls else 0.0
    sim_span = (max(sims) - min(sims)) / 60.0 if sims else 0.0
    end = next((r for r in soak if r.get("kind") == "soak_end"), {})
    link = [
        f"{d.replace('_', ' ')}: {c.get('received', 0)} datagrams, {c.get('lost', 0)} lost, "
        f"{c.get('delayed', 0)} reordered, {c.get('duplicated', 0)} duplicated, "
        f"{c.get('cut', 0)} cut"
        for d, c in (end.get("proxy") or {}).items()
    ]
    return [
        f"soak {folder}: {span:.1f} min wall, {sim_span:.1f} min sim, {len(ends)} missions "
        f"({', '.join(f'{n} {k}' for k, n in sorted(outcomes.items())) or 'none'})",
        f"faults injected: {sum(kinds.values())} "
        f"({', '.join(f'{n} {k}' for k, n in sorted(kinds.items())) or 'none'})",
        *(f"MAVLink {line}" for line in link),
    ]


def format_report(results: list[InvariantResult], header: list[str] | None = None) -> str:
    w = max(len(r.name) for r in results)
    lines = [*(header or []), ""]
    lines.append(f"{'invariant':<{w}}  {'checked':>8}  {'violations':>10}  result")
    lines.append(f"{'-' * w}  {'-' * 8}  {'-' * 10}  ------")
    for r in results:
        lines.append(
            f"{r.name:<{w}}  {r.checked:>8}  {len(r.violations):>10}  {'PASS' if r.ok else 'FAIL'}"
        )
    details = [r for r in results if r.detail or r.violations]
    if details:
        lines.append("")
    for r in details:
        if r.detail:
            lines.append(f"{r.name}: {r.detail}")
        for v in r.violations[:8]:
            lines.append(f"  FAIL {v}")
        if len(r.violations) > 8:
            lines.append(f"  ... and {len(r.violations) - 8} more (report.json has them all)")
    lines.append("")
    lines.append("all invariants hold" if all(r.ok for r in results) else "INVARIANTS FAILED")
    return "\n".join(lines)


def write_report(folder: Path, results: list[InvariantResult]) -> str:
    text = format_report(results, summary_lines(folder))
    (folder / "report.txt").write_text(text + "\n")
    data = [{**asdict(r), "ok": r.ok} for r in results]
    (folder / "report.json").write_text(json.dumps(data, indent=2) + "\n")
    return text
