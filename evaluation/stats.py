"""Success-rate statistics (pure)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, Protocol


class Outcome(Protocol):
    """What every episode record (door, reach) says of how it ended."""

    @property
    def success(self) -> bool: ...

    @property
    def outcome(self) -> str: ...


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """The Wilson score interval of a binomial proportion (95% by default).

    Unlike the normal approximation it stays inside [0, 1] and is sensible at 0/n and n/n,
    which is where visual-servoing methods often sit.
    """
    if n <= 0:
        raise ValueError(f"wilson_interval: n must be > 0, got {n}")
    if not 0 <= successes <= n:
        raise ValueError(f"wilson_interval: successes must be in [0, {n}], got {successes}")
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return max(0.0, centre - half), min(1.0, centre + half)


def quat_chord_to_deg(d: float) -> float:
    """The rotation angle (degrees) of a quaternion-difference norm ``min(|q - q*|, |q + q*|)``.

    Unit quaternions ``theta`` apart as rotations are ``theta / 2`` apart on the sphere, so
    their chord is ``2 sin(theta / 4)``: the judge's tolerance 0.03 is about 3.4 degrees.
    """
    if not 0.0 <= d <= math.sqrt(2.0) + 1e-9:  # the min of the two chords is <= sqrt(2)
        raise ValueError(f"quat_chord_to_deg: expected 0 <= d <= sqrt(2), got {d}")
    return math.degrees(4.0 * math.asin(min(d, math.sqrt(2.0)) / 2.0))


def tally(records: Sequence[Outcome]) -> dict[str, Any]:
    """The counts every results row starts with, as row fields: episodes, successes with
    their Wilson interval, collisions, and crashed (the episode itself failed to run:
    an error, a timeout). ``records`` must not be empty."""
    successes = sum(r.success for r in records)
    lo, hi = wilson_interval(successes, len(records))
    return {
        "episodes": len(records),
        "successes": successes,
        "ci_low": lo,
        "ci_high": hi,
        "collisions": sum(r.outcome == "collision" for r in records),
        "crashed": sum(r.outcome in ("crashed", "timeout") for r in records),
    }
