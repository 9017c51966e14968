"""``python -m fuzz`` / ``python fuzz/run.py``: run the atheris fuzzers for a bounded time.

Each target runs in its own subprocess (:mod:`fuzz.worker`: libFuzzer exits the process
when it is done), one after another; the table at the end says, per target, how many
inputs ran, how fast, and whether it crashed. Exit 1 if any target crashed (its input is
in ``tests/fuzz/corpus/<target>/crash-*``), 2 if atheris is missing.
"""

from __future__ import annotations

import argparse
import re
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from fuzz.targets import REPO, TARGETS

_RUNS = re.compile(r"stat::number_of_executed_units:\s*(\d+)")
_DONE = re.compile(r"Done (\d+) runs in (\d+) second")
_GRACE_S = 60  # start-up (instrumenting imports) and the final stats, on a loaded machine


@dataclass
class Result:
    target: str
    executions: int
    seconds: float
    crashes: list[Path]
    rc: int

    @property
    def exec_per_s(self) -> float:
        return self.executions / self.seconds if self.seconds > 0 else 0.0


def run_target(name: str, seconds: int, seed: int = 0, verbose: bool = False) -> Result:
    """One target for ``seconds`` in a subprocess; its output is kept for a crash report."""
    corpus = TARGETS[name].corpus
    before = set(corpus.glob("crash-*"))
    scratch = tempfile.TemporaryDirectory(prefix=f"i2s-fuzz-{name}-")  # the worker cannot clean up
    cmd = [
        sys.executable,
        "-m",
        "fuzz.worker",
        name,
        str(seconds),
        f"--seed={seed}",
        f"--scratch={scratch.name}",
    ]
    t0 = time.monotonic()
    try:
        proc = subprocess.run(
            cmd, cwd=REPO, capture_output=True, text=True, timeout=seconds + _GRACE_S
        )
        rc, out = proc.returncode, proc.stdout + proc.stderr
    except subprocess.TimeoutExpired as e:
        got = b"".join(
            x if isinstance(x, bytes) else (x or "").encode() for x in (e.stdout, e.stderr)
        )
        rc, out = -9, f"{got.decode(errors='replace')}\n(killed: ran past {seconds + _GRACE_S} s)"
    elapsed = time.monotonic() - t0
    scratch.cleanup()
    if rc == 2 and "atheris is not installed" in out:
        print(out.strip(), file=sys.stderr)
        sys.exit(2)
    m = _RUNS.search(out) or _DONE.search(out)
    runs = int(m.group(1)) if m else 0
    done = _DONE.search(out)
    fuzz_s = float(done.group(2)) if done else elapsed
    for kind in ("timeout", "oom", "leak"):  # a hang is a crash too: one name for the replay
        for f in corpus.glob(f"{kind}-*"):
            f.rename(f.with_name(f"crash-{f.name}"))
    crashes = sorted(set(corpus.glob("crash-*")) - before)
    if verbose or rc != 0 or crashes:
        print(out[-6000:], file=sys.stderr)
    return Result(name, runs, max(fuzz_s, 1.0), crashes, rc)


def table(results: list[Result]) -> str:
    rows = [("target", "executions", "exec/s", "crashes")]
    for r in results:
        crashed = len(r.crashes) or (1 if r.rc != 0 else 0)
        rows.append((r.target, str(r.executions), f"{r.exec_per_s:.0f}", str(crashed)))
    widths = [max(len(row[i]) for row in rows) for i in range(4)]
    lines = [
        "  ".join(
            c.ljust(w) if i == 0 else c.rjust(w)
            for i, (c, w) in enumerate(zip(row, widths, strict=True))
        )
        for row in rows
    ]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fuzz", description=__doc__)
    which = ap.add_mutually_exclusive_group(required=True)
    which.add_argument("--target", choices=sorted(TARGETS), action="append", help="repeatable")
    which.add_argument("--all", action="store_true", help="every target, one after another")
    which.add_argument("--list", action="store_true", help="the targets and their properties")
    ap.add_argument("--seconds", type=int, default=30, help="per target (default 30)")
    ap.add_argument("--seed", type=int, default=0, help="libFuzzer -seed (0: from the clock)")
    ap.add_argument("-v", "--verbose", action="store_true", help="show libFuzzer's output")
    args = ap.parse_args(argv)
    if args.list:
        for t in TARGETS.values():
            print(f"{t.name:14s} {t.summary}")
        return 0
    if args.seconds < 1:
        ap.error(f"--seconds: expected >= 1, got {args.seconds}")
    names = sorted(TARGETS) if args.all else args.target
    results = []
    for i, name in enumerate(names, 1):
        print(f"[{i}/{len(names)}] fuzzing {name} for {args.seconds} s ...", flush=True)
        r = run_target(name, args.seconds, args.seed, args.verbose)
        for c in r.crashes:
            print(f"  crash: {c.relative_to(REPO)}", flush=True)
        results.append(r)
    print(table(results))
    return 1 if any(r.crashes or r.rc != 0 for r in results) else 0
