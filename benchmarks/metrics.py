"""The machine-readable result of a benchmark: its headline metrics.

Every benchmark takes ``--json PATH`` and writes there, next to the table it prints::

    {"benchmark": "servo_step",
     "metrics": [{"name": "bare DIS-MEDIUM, 256 px", "value": 4.1, "unit": "ms"},
                 {"name": "rtvs step, 256 px", "value": 9.8, "unit": "ms",
                  "ref": "bare DIS-MEDIUM, 256 px",
                  "ratio": {"numerator": "rtvs step, 256 px",
                            "denominator": "bare DIS-MEDIUM, 256 px", "value": 2.39}}],
     "info": {...}}

A metric with a ``ref`` is compared with that other metric of the same run (its
denominator): ``benchmarks/run_all.py`` prints the ratio next to it. Ratios are only ever
taken between numbers measured in one run, since these machines are noisy.
"""

from __future__ import annotations

import argparse
import json
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

FORMAT = 1


@dataclass(frozen=True)
class Metric:
    """One headline number; ``ref``: the name of the metric it is divided by (or None)."""

    name: str
    value: float
    unit: str
    ref: str | None = None

    def __post_init__(self) -> None:
        if not self.name:
            raise ValueError("Metric.name: must not be empty")
        if self.ref == self.name:
            raise ValueError(f"Metric.ref: {self.name!r} cannot be its own reference")


def add_json_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--json",
        type=Path,
        default=None,
        metavar="PATH",
        help="also write the headline metrics to PATH (JSON; see benchmarks/metrics.py)",
    )


def _number(x: float) -> float | None:
    """JSON has no NaN or infinity: those are written as null."""
    return float(x) if math.isfinite(x) else None


def ratio(metric: Metric, by_name: dict[str, Metric]) -> float | None:
    """``metric / its ref``, or None (no ref, ref absent, a value not finite, or ref 0)."""
    if metric.ref is None or metric.ref not in by_name:
        return None
    num, den = metric.value, by_name[metric.ref].value
    if not (math.isfinite(num) and math.isfinite(den)) or den == 0:
        return None
    return num / den


def to_json(benchmark: str, metrics: Iterable[Metric], **info: Any) -> dict[str, Any]:
    metrics = list(metrics)
    names = [m.name for m in metrics]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ValueError(f"{benchmark}: metric names must be unique, repeated: {dup}")
    by_name = {m.name: m for m in metrics}
    rows: list[dict[str, Any]] = []
    for m in metrics:
        row: dict[str, Any] = {"name": m.name, "value": _number(m.value), "unit": m.unit}
        if m.ref is not None:
            if m.ref not in by_name:
                raise ValueError(f"{benchmark}: metric {m.name!r} refers to {m.ref!r}, absent")
            r = ratio(m, by_name)
            row["ref"] = m.ref
            row["ratio"] = {"numerator": m.name, "denominator": m.ref, "value": r}
        rows.append(row)
    return {"format": FORMAT, "benchmark": benchmark, "metrics": rows, "info": info}


def write_json(path: Path | None, benchmark: str, metrics: Iterable[Metric], **info: Any) -> None:
    """Write the metrics to ``path`` (nothing if None)."""
    if path is None:
        return
    doc = to_json(benchmark, metrics, **info)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=1, default=str) + "\n")


def read_json(path: Path) -> tuple[str, list[Metric]]:
    """(benchmark, metrics) from a file :func:`write_json` wrote; null values read as NaN."""
    doc = json.loads(path.read_text())
    if not isinstance(doc, dict) or "metrics" not in doc:
        raise ValueError(f"{path}: not a benchmark result (no 'metrics')")
    out = []
    for i, row in enumerate(doc["metrics"]):
        try:
            value = math.nan if row["value"] is None else float(row["value"])
            out.append(Metric(str(row["name"]), value, str(row["unit"]), row.get("ref")))
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"{path}: metrics[{i}] = {row!r}: {e}") from None
    return str(doc.get("benchmark", path.stem)), out
