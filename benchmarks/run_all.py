"""Run every benchmark, one at a time, each in its own process, and print ONE table.

    python benchmarks/run_all.py                      # all, about 10-15 min on 2 cores
    python benchmarks/run_all.py --quick              # a smoke check, about 3-4 min
    python benchmarks/run_all.py --only servo_step,sitl_rtf --json bench.json
    python benchmarks/run_all.py --quality-model runs/door9-64-small/model \\
        --quality-data data/door9-64-eval             # adds the subgoal-quality benchmark

Each benchmark script writes its headline metrics with ``--json`` (benchmarks/metrics.py);
this runner gives each a budget of parameters that fits the run, shows which one runs and
for how long, and prints the metrics in one table with a ratio column: each metric that
names a reference is divided by that reference, measured in the same run (servo step /
bare DIS flow, SITL sim seconds per wall second, jitter with a foresight / without, ...).
The header holds the CPU count, the load average at start and end and torch's threads,
since these machines are noisy. A benchmark that fails shows its error in its row; the
others still run; the exit code is then 1.

Ports: the benchmarks' PX4 instances are 230-239 (children get ``$I2S_SITL_INSTANCES``
= ``--sitl-instances``) and their Zenoh ports 19600-19699 (``sitl_rtf`` takes 19600-19601,
the reach agent ``$I2S_AGENT_PORTS`` = 19610-19619; an embedded SITL takes a free
ephemeral port).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

if __package__ in (None, ""):  # run as a script: make ``benchmarks`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rich.console import Console
from rich.markup import escape

from benchmarks.metrics import read_json
from benchmarks.summary import Result, failed, render, to_json

BENCH_DIR = Path(__file__).resolve().parent
ZENOH_PORT = 19600  # this runner's Zenoh/UDP range is 19600-19699
AGENT_PORTS = "19610-19619"

#: Why a benchmark cannot run here (None: it can), from the runner's options and machine.
SkipRule = Callable[[argparse.Namespace, dict[str, Any]], str | None]


def _no_skip(args: argparse.Namespace, machine: dict[str, Any]) -> str | None:
    return None


def _needs_cuda(args: argparse.Namespace, machine: dict[str, Any]) -> str | None:
    return None if machine.get("cuda") else "no CUDA device (the GPU recipe runs on a GPU)"


def _needs_quality_inputs(args: argparse.Namespace, machine: dict[str, Any]) -> str | None:
    if not (args.quality_model and args.quality_data):
        return "give --quality-model and --quality-data (a trained model, an eval dataset)"
    for flag, p in (("--quality-model", args.quality_model), ("--quality-data", args.quality_data)):
        if not Path(p).is_dir():
            return f"{flag}: no such folder {p!r}"
    return None


@dataclass(frozen=True)
class Bench:
    """One benchmark script and the arguments that keep it within the run's budget.
    ``quick`` None: left out of ``--quick``. In an argument, ``{tmp}`` is a scratch folder,
    ``{quality_model}`` and ``{quality_data}`` the runner's options of those names."""

    script: Path
    what: str
    full: tuple[str, ...]
    timeout_s: float
    quick: tuple[str, ...] | None = None
    quick_timeout_s: float = 180.0
    skip: SkipRule = _no_skip


def _bench(script: str, what: str, *full: str, timeout_s: float, **kw: Any) -> Bench:
    return Bench(BENCH_DIR / script, what, tuple(full), timeout_s, **kw)


BENCHMARKS: dict[str, Bench] = {
    "servo_step": _bench(
        "servo_step.py", "servo step stages vs bare DIS flow", "--reps", "30",
        timeout_s=300, quick=("--reps", "5", "--sizes", "128"), quick_timeout_s=120,
    ),
    "sitl_rtf": _bench(
        "sitl_rtf.py", "SITL real-time factor", "--sim-seconds", "10", "--port", str(ZENOH_PORT),
        timeout_s=300, quick=("--sim-seconds", "3", "--port", str(ZENOH_PORT)),
        quick_timeout_s=120,
    ),
    "world_render": _bench(
        "world_render.py", "door-world render cost, door vs door-easy", "--seeds", "8",
        timeout_s=300, quick=("--seeds", "2"), quick_timeout_s=120,
    ),
    "control_loop": _bench(
        "control_loop.py", "setpoint jitter and latency, with foresight loads; the recording's cost", "--seconds", "8",
        timeout_s=420,
        quick=("--seconds", "2", "--warmup", "0.5", "--loads", "none,numpy"),
    ),
    "foresight": _bench(
        "foresight.py", "ip2p latency per step and size; ticker jitter", "--repeats", "2",
        "--seconds", "5", timeout_s=900,
        quick=("--repeats", "1", "--seconds", "2", "--sizes", "64"), quick_timeout_s=240,
    ),
    "warp_foresight": _bench(
        "warp_foresight.py", "warp foresight latency (the shipped door model)", "--repeats",
        "20", timeout_s=180, quick=("--repeats", "3"), quick_timeout_s=120,
    ),
    "eval_throughput": _bench(
        "eval_throughput.py", "i2s-flight eval door: episodes/min, sim-s per wall-s",
        "--seeds", "1000000-1000001", timeout_s=600,
        quick=("--seeds", "1000000", "--timeout-s", "240"), quick_timeout_s=300,
    ),
    "closed_loop": _bench(
        "closed_loop.py", "controller convergence, kinematic camera", "--episodes", "5",
        "--size", "64", "--only", "rtvs,lm,cam-axis", timeout_s=600,
    ),
    "reach": _bench(
        "reach.py", "reach success, xArm agent", "--tasks", "red_cube", "--methods", "oracle",
        "final-image+rtvs", "--seeds", "2", timeout_s=420,
    ),
    "foresight_quality": Bench(
        BENCH_DIR / "foresight_quality.py", "subgoal quality of a trained model",
        ("--model", "{quality_model}", "--data", "{quality_data}", "--pairs", "16", "--steps",
         "10", "--quiet"), 600, skip=_needs_quality_inputs,
    ),
    "gpu_recipe": _bench(
        "gpu_recipe.py", "train + generate on a GPU", "--minutes", "2", "--size", "64",
        "--episodes", "8", "--frames", "3", "--vae-steps", "50", "--gen-steps", "10,50",
        "--gen-repeats", "1", "--data", "{tmp}/recipe-data", timeout_s=600, skip=_needs_cuda,
    ),
}  # fmt: skip


#: The benchmarks that run torch: only for them is torch probed (importing it costs seconds).
TORCH_BENCHMARKS = ("foresight", "foresight_quality", "gpu_recipe")


def probe_machine(torch: bool = True) -> dict[str, Any]:
    """CPU count, load average and torch's defaults (in a child: the runner stays light)."""
    code = "import json, torch; print(json.dumps([torch.__version__, torch.get_num_threads(), torch.cuda.is_available()]))"  # noqa: E501
    machine: dict[str, Any] = {"cpus": os.cpu_count(), "load_start": list(os.getloadavg())}
    if not torch:
        machine["torch"], machine["torch_threads"], machine["cuda"] = "not probed", "?", False
        return machine
    try:
        out = subprocess.run(
            [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True
        ).stdout
        machine["torch"], machine["torch_threads"], machine["cuda"] = json.loads(out)
    except (subprocess.SubprocessError, json.JSONDecodeError, ValueError) as e:
        machine["torch"], machine["torch_threads"], machine["cuda"] = f"unknown ({e})", "?", False
    return machine


def _last_line(log: Path) -> str:
    lines = [ln.strip() for ln in log.read_text(errors="replace").splitlines() if ln.strip()]
    return lines[-1][:160] if lines else ""


def _stop(proc: subprocess.Popen[bytes]) -> None:
    """Our child and its own children (its session), TERM then KILL."""
    for sig, wait_s in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(timeout=wait_s)
            return
        except subprocess.TimeoutExpired:
            continue


def run_one(
    name: str,
    bench: Bench,
    extra: tuple[str, ...],
    timeout_s: float,
    workdir: Path,
    env: dict[str, str],
    console: Console,
    tick_s: float = 30.0,
    fill: dict[str, str] | None = None,
) -> Result:
    """Run one benchmark script to completion (or its timeout) and read its metrics;
    ``fill``: the values of ``{key}`` placeholders in the arguments (``tmp``: ``workdir``)."""
    out_json, log = workdir / f"{name}.json", workdir / f"{name}.log"
    args = list(extra)
    for key, value in {"tmp": str(workdir), **(fill or {})}.items():
        args = [a.replace(f"{{{key}}}", value) for a in args]
    cmd = [sys.executable, str(bench.script), *args, "--json", str(out_json)]
    shown = " ".join([Path(bench.script).name, *args])
    t0 = time.monotonic()
    with log.open("wb") as f:
        proc = subprocess.Popen(
            cmd, stdout=f, stderr=subprocess.STDOUT, env=env, start_new_session=True
        )
        try:
            while True:
                try:
                    proc.wait(timeout=tick_s)
                    break
                except subprocess.TimeoutExpired:
                    elapsed = time.monotonic() - t0
                    if elapsed > timeout_s:
                        _stop(proc)
                        return Result(
                            name, "failed", elapsed, error=f"timed out after {timeout_s:.0f} s",
                            command=[shown],
                        )  # fmt: skip
                    tail = escape(_last_line(log)[:90])
                    console.print(f"      {name}: {elapsed:.0f} s ... {tail}")
        finally:
            if proc.poll() is None:  # interrupted: leave nothing behind
                _stop(proc)
    seconds = time.monotonic() - t0
    if proc.returncode != 0:
        err = f"exit {proc.returncode}: {_last_line(log)}"
        return Result(name, "failed", seconds, error=err, command=[shown])
    if not out_json.is_file():
        return Result(name, "failed", seconds, error="no --json output written", command=[shown])
    try:
        _, metrics = read_json(out_json)
    except ValueError as e:
        return Result(name, "failed", seconds, error=str(e), command=[shown])
    return Result(name, "ok", seconds, metrics=metrics, command=[shown])


def select(only: str) -> list[str]:
    names = [n.strip() for n in only.split(",") if n.strip()] if only else list(BENCHMARKS)
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        raise ValueError(f"--only: unknown benchmark(s) {unknown}; known: {', '.join(BENCHMARKS)}")
    return names


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--quick", action="store_true", help="smaller budgets, fewer benchmarks")
    ap.add_argument("--only", default="", help=f"comma-separated, of: {', '.join(BENCHMARKS)}")
    ap.add_argument("--json", type=Path, default=None, help="write every metric here (JSON)")
    ap.add_argument("--logs", type=Path, default=None, help="keep each benchmark's output here")
    ap.add_argument("--sitl-instances", default="230-239", help="PX4 instances, FIRST-LAST")
    ap.add_argument("--quality-model", default="", help="foresight_quality: a model folder")
    ap.add_argument("--quality-data", default="", help="foresight_quality: an eval dataset")
    args = ap.parse_args(argv)
    try:
        names = select(args.only)
    except ValueError as e:
        ap.error(str(e))
    if args.quick and not args.only:
        names = [n for n in names if BENCHMARKS[n].quick is not None]
    console = Console(width=160)
    t_all = time.monotonic()
    machine = probe_machine(torch=any(n in TORCH_BENCHMARKS for n in names))
    env = {**os.environ, "I2S_SITL_INSTANCES": args.sitl_instances, "I2S_AGENT_PORTS": AGENT_PORTS}
    fill = {"quality_model": args.quality_model, "quality_data": args.quality_data}
    results: list[Result] = []
    with tempfile.TemporaryDirectory(prefix="i2s-bench-") as tmp:
        workdir = args.logs or Path(tmp)
        workdir.mkdir(parents=True, exist_ok=True)
        for i, name in enumerate(names, 1):
            b = BENCHMARKS[name]
            head = f"[{i}/{len(names)}] {name} ({b.what})"
            reason = b.skip(args, machine)
            if reason is not None:
                console.print(f"{head}: skipped, {reason}")
                results.append(Result(name, "skipped", error=reason))
                continue
            quick = args.quick and b.quick is not None
            extra = b.quick if quick and b.quick is not None else b.full
            timeout_s = b.quick_timeout_s if quick else b.timeout_s
            console.print(f"{head}, elapsed {time.monotonic() - t_all:.0f} s")
            r = run_one(name, b, extra, timeout_s, workdir, env, console, fill=fill)
            verdict = "[green]ok[/]" if r.status == "ok" else f"[red]failed[/]: {escape(r.error)}"
            console.print(f"      {name}: {verdict} in {r.seconds:.0f} s")
            results.append(r)
        machine["load_end"] = list(os.getloadavg())
        machine["seconds"] = round(time.monotonic() - t_all, 1)
        title = (
            f"i2s-flight benchmarks{' (--quick)' if args.quick else ''}: "
            f"{machine['seconds']:.0f} s in all"
        )
        console.print(render(results, machine, title))
        if args.logs:
            console.print(f"outputs of each benchmark: {args.logs}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(to_json(results, machine, args.quick), indent=1) + "\n")
    bad = failed(results)
    if bad:
        console.print(f"[red]failed: {', '.join(bad)}[/]")
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
