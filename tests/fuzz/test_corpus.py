"""Every corpus file through its target's property: the seeds, and every crash the
fuzzers found (``crash-*``: the regression tests of the fixes). A new crash file that
``python -m fuzz`` writes is picked up here as it is, with no code to add."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from fuzz import mavlink_shim
from fuzz.targets import TARGETS

SHIM_INSTANCE = 224  # apart from the fuzzer's shim (222) and the property tests' (221)
FILES = sorted((name, p) for name, t in TARGETS.items() for p in t.corpus.glob("*") if p.is_file())


def _replay_shim(data: bytes) -> None:
    with mavlink_shim.ShimHarness(SHIM_INSTANCE) as h:
        h.run(data)


def _property(target: str) -> Callable[[bytes], None]:
    return _replay_shim if target == "mavlink_shim" else TARGETS[target].check()


def test_every_target_has_seeds() -> None:
    for name, t in TARGETS.items():
        assert list(t.corpus.glob("seed-*")), (
            f"{name}: no seed corpus in {t.corpus} (python -m fuzz.make_corpus)"
        )


@pytest.mark.parametrize(("target", "path"), FILES, ids=[f"{t}/{p.name}" for t, p in FILES])
def test_corpus_file_satisfies_its_property(target: str, path: Path) -> None:
    _property(target)(path.read_bytes())
