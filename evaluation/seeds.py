"""Seed lists from the command line: ``1000000-1000049``, ``3,5,9`` or a mix."""

from __future__ import annotations

from i2s_flight.datasets.format import EVAL_SEED_START

MAX_SEEDS = 100_000


def parse_seeds(text: str) -> list[int]:
    """``"A-B"`` (inclusive), ``"A,B,C"`` or a mix such as ``"1-3,7"``, in order, no repeats."""
    seeds: list[int] = []
    for part in text.replace(" ", "").split(","):
        if not part:
            raise ValueError(f"--seeds: empty item in {text!r}")
        lo_s, sep, hi_s = part.partition("-")
        try:
            lo = int(lo_s)
            hi = int(hi_s) if sep else lo
        except ValueError:
            raise ValueError(
                f"--seeds: {part!r} is not a seed or a range A-B (in {text!r})"
            ) from None
        if lo < 0 or hi < lo:
            raise ValueError(f"--seeds: range {part!r} must have 0 <= A <= B")
        if hi - lo + 1 + len(seeds) > MAX_SEEDS:
            raise ValueError(f"--seeds: more than {MAX_SEEDS} seeds in {text!r}")
        seeds.extend(s for s in range(lo, hi + 1) if s not in seeds)
    return seeds


def training_seeds(seeds: list[int]) -> list[int]:
    """The seeds below the held-out range (rooms a foresight model may have trained on)."""
    return [s for s in seeds if s < EVAL_SEED_START]
