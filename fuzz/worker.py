"""One atheris run of one target, in this process: ``python -m fuzz.worker NAME SECONDS``.

libFuzzer mutates the target's committed corpus (read only: new inputs go to a scratch
folder, so a CI run never rewrites the repository) and stops after ``SECONDS``, or at the
first crash, hang (``-timeout``) or out-of-memory, which it writes to
``tests/fuzz/corpus/<target>/crash-<sha1>``: commit it, and ``tests/fuzz/test_corpus.py``
replays it for ever after. The runner (:mod:`fuzz.cli`) reads the final stats it prints.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile

from fuzz.targets import INSTRUMENTED, TARGETS

os.environ.setdefault("MAVLINK20", "1")

DEFAULT_TIMEOUT_S = 10  # one input taking longer is a hang
DEFAULT_MAX_LEN = 8192  # bytes; the corpus's real payloads are shorter (frames are small)
RSS_LIMIT_MB = 2048


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m fuzz.worker", description=__doc__)
    ap.add_argument("target", choices=sorted(TARGETS))
    ap.add_argument("seconds", type=int)
    ap.add_argument("--timeout-s", type=int, default=DEFAULT_TIMEOUT_S)
    ap.add_argument("--max-len", type=int, default=DEFAULT_MAX_LEN)
    ap.add_argument("--seed", type=int, default=0, help="libFuzzer -seed (0: from the clock)")
    ap.add_argument("--scratch", help="where new inputs go (default: a new temporary folder)")
    args = ap.parse_args(argv)
    try:
        import atheris
    except ImportError:
        print(
            "atheris is not installed: pip install -e '.[fuzz]' (x86_64, Python < 3.13); "
            "the hypothesis fuzz tests (pytest tests/fuzz) run without it",
            file=sys.stderr,
        )
        return 2
    target = TARGETS[args.target]
    with atheris.instrument_imports(
        include=list(INSTRUMENTED), exclude=list(target.uninstrumented)
    ):
        check = target.check()
    scratch = args.scratch or tempfile.mkdtemp(prefix=f"i2s-fuzz-{target.name}-")
    libfuzzer_args = [
        sys.argv[0],
        scratch,
        str(target.corpus),
        f"-max_total_time={args.seconds}",
        f"-timeout={args.timeout_s}",
        f"-max_len={args.max_len}",
        f"-rss_limit_mb={RSS_LIMIT_MB}",
        f"-artifact_prefix={target.corpus}/",  # libFuzzer names them crash-, timeout-, oom-
        f"-seed={args.seed}",
        "-print_final_stats=1",
    ]
    atheris.Setup(libfuzzer_args, check)
    atheris.Fuzz()  # exits the process: 0 when the time is up, non-zero on a crash
    return 0


if __name__ == "__main__":
    sys.exit(main())
