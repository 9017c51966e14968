"""The one table of ``run_all.py``: every benchmark's headline metrics, with each ratio
taken against a reference measured in the same run, and the machine's state around it.

Pure assembly (results in, rows and a rich table out), so it is tested on hand-made
metrics without running anything.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from rich.markup import escape
from rich.table import Table

from benchmarks.metrics import Metric, ratio

STATUSES = ("ok", "failed", "skipped")


@dataclass
class Result:
    """What one benchmark run gave: ``ok`` with metrics, ``failed`` with an error, or
    ``skipped`` with the reason."""

    name: str
    status: str
    seconds: float = 0.0
    metrics: list[Metric] = field(default_factory=list)
    error: str = ""
    command: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        if self.status not in STATUSES:
            raise ValueError(f"Result.status: expected one of {STATUSES}, got {self.status!r}")


@dataclass(frozen=True)
class Row:
    benchmark: str
    metric: str
    value: str
    unit: str
    ratio: str = ""
    reference: str = ""


def fmt(x: float) -> str:
    """Three significant figures or so, never scientific for the usual ranges."""
    if not math.isfinite(x):
        return "n/a"
    a = abs(x)
    if a == 0 or a >= 100:
        return f"{x:.0f}"
    if a >= 10:
        return f"{x:.1f}"
    if a >= 0.01:
        return f"{x:.2f}"
    return f"{x:.2g}"


def ratio_unit(unit: str, ref_unit: str) -> str:
    """'x' between like units; else num/den ('count' per 'min' reads '/min')."""
    if unit == ref_unit:
        return "x"
    return f"/{ref_unit}" if unit == "count" else f"{unit}/{ref_unit}"


def rows(results: list[Result]) -> list[Row]:
    """One row per metric of every ok benchmark (ratio against its ``ref`` of the same
    benchmark, same run); one row per failed or skipped benchmark with its error."""
    out: list[Row] = []
    for r in results:
        if r.status == "failed":
            out.append(Row(r.name, "FAILED", "", "", "", r.error or "no error message"))
            continue
        if r.status == "skipped":
            out.append(Row(r.name, "skipped", "", "", "", r.error))
            continue
        if not r.metrics:
            out.append(Row(r.name, "FAILED", "", "", "", "no metrics written"))
            continue
        by_name = {m.name: m for m in r.metrics}
        for m in r.metrics:
            q, text, ref = ratio(m, by_name), "", ""
            if m.ref is not None:
                ref_m = by_name.get(m.ref)
                if ref_m is None:
                    ref = f"{m.ref} (absent)"
                else:
                    ref = m.ref
                    text = "n/a" if q is None else f"{fmt(q)} {ratio_unit(m.unit, ref_m.unit)}"
            out.append(Row(r.name, m.name, fmt(m.value), m.unit, text, ref))
    return out


def failed(results: list[Result]) -> list[str]:
    """Names of the benchmarks that failed or wrote no metric (a skip is no failure)."""
    return [r.name for r in results if r.status == "failed" or (r.status == "ok" and not r.metrics)]


def machine_line(machine: dict[str, Any]) -> str:
    def load(key: str) -> str:
        v = machine.get(key)
        return " / ".join(f"{x:.2f}" for x in v) if v else "?"

    torch = (
        f"torch {machine['torch']}, {machine.get('torch_threads', '?')} threads by default "
        f"(the foresight benchmarks run with 1); CUDA: {machine.get('cuda', '?')}"
        if machine.get("torch", "not probed") != "not probed"
        else "torch not probed (no torch benchmark selected)"
    )
    return (
        f"{machine.get('cpus', '?')} CPUs; load average (1/5/15 min) "
        f"{load('load_start')} at start, {load('load_end')} at end; {torch}"
    )


def render(results: list[Result], machine: dict[str, Any], title: str) -> Table:
    table = Table(title=f"{title}\n{machine_line(machine)}", title_justify="left")
    for col, justify in (
        ("benchmark", "left"),
        ("metric", "left"),
        ("value", "right"),
        ("unit", "left"),
        ("ratio", "right"),
        ("vs (same run)", "left"),
    ):
        table.add_column(col, justify=justify)  # type: ignore[arg-type]
    last = ""
    for row in rows(results):
        style = "red" if row.metric == "FAILED" else ("dim" if row.metric == "skipped" else None)
        first = row.benchmark if row.benchmark != last else ""
        cells = (first, row.metric, row.value, row.unit, row.ratio, row.reference)
        table.add_row(*(escape(c) for c in cells), style=style)  # an error may hold [brackets]
        last = row.benchmark
    seconds = {r.name: f"{r.name} {r.seconds:.0f} s" for r in results if r.status != "skipped"}
    table.caption = "wall time: " + ", ".join(seconds.values())
    return table


def to_json(results: list[Result], machine: dict[str, Any], quick: bool) -> dict[str, Any]:
    def number(x: float) -> float | None:
        return x if math.isfinite(x) else None

    bench = []
    for r in results:
        by_name = {m.name: m for m in r.metrics}
        bench.append(
            {
                "name": r.name,
                "status": r.status,
                "seconds": round(r.seconds, 2),
                "error": r.error,
                "command": r.command,
                "metrics": [
                    {
                        "name": m.name,
                        "value": number(m.value),
                        "unit": m.unit,
                        "ref": m.ref,
                        "ratio": ratio(m, by_name),
                    }
                    for m in r.metrics
                ],
            }
        )
    return {"machine": machine, "quick": quick, "failed": failed(results), "benchmarks": bench}
