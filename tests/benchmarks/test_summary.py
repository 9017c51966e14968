"""The one table of run_all: ratios against same-run references, failures and skips in
their rows, and the metrics file format, on hand-made metrics."""

from __future__ import annotations

import io
import json
import math
from pathlib import Path

import pytest
from rich.console import Console

from benchmarks.metrics import Metric, read_json, to_json, write_json
from benchmarks.summary import Result, failed, fmt, render, rows
from benchmarks.summary import to_json as summary_json

SERVO = [
    Metric("bare DIS-MEDIUM, 256 px", 4.0, "ms"),
    Metric("rtvs step, 256 px", 10.0, "ms", ref="bare DIS-MEDIUM, 256 px"),
]
EVAL = [
    Metric("sim time flown", 50.0, "s", ref="episode wall time, sum"),
    Metric("episode wall time, sum", 20.0, "s"),
    Metric("episodes flown", 2.0, "count", ref="eval command wall time"),
    Metric("eval command wall time", 0.5, "min"),
]


def test_rows_divide_each_metric_by_its_reference_of_the_same_run() -> None:
    out = rows([Result("servo_step", "ok", 3.0, SERVO), Result("eval_throughput", "ok", 9, EVAL)])
    by = {(r.benchmark, r.metric): r for r in out}
    step = by[("servo_step", "rtvs step, 256 px")]
    assert (step.value, step.unit, step.ratio) == ("10.0", "ms", "2.50 x")
    assert step.reference == "bare DIS-MEDIUM, 256 px"
    assert by[("servo_step", "bare DIS-MEDIUM, 256 px")].ratio == ""
    assert by[("eval_throughput", "sim time flown")].ratio == "2.50 x"  # sim-s per wall-s
    assert by[("eval_throughput", "episodes flown")].ratio == "4.00 /min"
    assert [r.metric for r in out[:2]] == [m.name for m in SERVO]  # the benchmark's order


def test_a_ratio_is_never_taken_across_benchmarks() -> None:
    """Same metric names in two benchmarks: each is divided by its own run's reference."""
    other = [
        Metric("bare DIS-MEDIUM, 256 px", 8.0, "ms"),
        Metric("x", 16.0, "ms", ref=SERVO[0].name),
    ]
    out = rows([Result("a", "ok", 1, SERVO), Result("b", "ok", 1, other)])
    assert [r.ratio for r in out if r.ratio] == ["2.50 x", "2.00 x"]


def test_failed_and_skipped_benchmarks_show_their_error_and_only_failures_count() -> None:
    results = [
        Result("servo_step", "ok", 1, SERVO),
        Result("sitl_rtf", "failed", 2, error="exit 1: OSError: [Errno 98] Address in use"),
        Result("gpu_recipe", "skipped", error="no CUDA device"),
        Result("closed_loop", "ok", 1, []),  # exited 0 but wrote nothing
    ]
    out = rows(results)
    assert ("sitl_rtf", "FAILED", "exit 1: OSError: [Errno 98] Address in use") in [
        (r.benchmark, r.metric, r.reference) for r in out
    ]
    assert ("gpu_recipe", "skipped", "no CUDA device") in [
        (r.benchmark, r.metric, r.reference) for r in out
    ]
    assert failed(results) == ["sitl_rtf", "closed_loop"]
    text = _text(results)
    assert "[Errno 98] Address in use" in text and "no CUDA device" in text
    assert "rtvs step" in text


def test_missing_or_zero_references_give_no_ratio() -> None:
    ms = [
        Metric("a", 1.0, "ms", ref="gone"),
        Metric("zero", 0.0, "ms"),
        Metric("b", 2.0, "ms", ref="zero"),
        Metric("c", math.nan, "ms", ref="zero"),
    ]
    out = {r.metric: r for r in rows([Result("x", "ok", 1, ms)])}
    assert out["a"].ratio == "" and out["a"].reference == "gone (absent)"
    assert out["b"].ratio == "n/a" and out["c"].value == "n/a"


def test_header_names_cpus_load_and_torch_threads() -> None:
    machine = {
        "cpus": 2, "load_start": [4.5, 3.0, 2.0], "load_end": [5.25, 3.5, 2.5],
        "torch": "2.13.0", "torch_threads": 2, "cuda": False,
    }  # fmt: skip
    text = _text([Result("servo_step", "ok", 1, SERVO)], machine)
    assert "2 CPUs" in text and "4.50 / 3.00 / 2.00 at start" in text
    assert "5.25 / 3.50 / 2.50 at end" in text and "2 threads" in text


def test_summary_json_carries_the_same_ratios() -> None:
    doc = summary_json([Result("eval_throughput", "ok", 9, EVAL)], {"cpus": 2}, quick=True)
    got = {m["name"]: m["ratio"] for m in doc["benchmarks"][0]["metrics"]}
    assert got["sim time flown"] == pytest.approx(2.5) and got["episodes flown"] == 4.0
    assert got["episode wall time, sum"] is None and doc["failed"] == []
    json.dumps(doc, allow_nan=False)  # strict JSON


def test_metrics_file_round_trip_and_its_checks(tmp_path: Path) -> None:
    path = tmp_path / "m.json"
    write_json(path, "servo_step", [*SERVO, Metric("nan one", math.nan, "ms")], reps=3)
    doc = json.loads(path.read_text())
    assert doc["metrics"][1]["ratio"] == {
        "numerator": "rtvs step, 256 px", "denominator": "bare DIS-MEDIUM, 256 px", "value": 2.5,
    }  # fmt: skip
    assert doc["metrics"][2]["value"] is None and doc["info"] == {"reps": 3}
    name, back = read_json(path)
    assert name == "servo_step" and back[:2] == SERVO and math.isnan(back[2].value)
    with pytest.raises(ValueError, match="repeated"):
        to_json("b", [SERVO[0], SERVO[0]])
    with pytest.raises(ValueError, match="refers to 'nope', absent"):
        to_json("b", [Metric("a", 1.0, "ms", ref="nope")])
    with pytest.raises(ValueError, match="own reference"):
        Metric("a", 1.0, "ms", ref="a")
    with pytest.raises(ValueError, match="Result.status"):
        Result("a", "done")


def test_fmt_keeps_about_three_figures() -> None:
    assert [fmt(x) for x in (1234.5, 12.34, 1.234, 0.01234, 0.001234, 0.0)] == [
        "1234", "12.3", "1.23", "0.01", "0.0012", "0",
    ]  # fmt: skip


def _text(results: list[Result], machine: dict[str, object] | None = None) -> str:
    console = Console(width=250, record=True, file=io.StringIO())
    console.print(render(results, machine or {"cpus": 2}, "t"))
    return console.export_text()
