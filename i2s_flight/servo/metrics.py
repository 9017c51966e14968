"""How well a servo converged: per-subgoal figures from the steps a flight logged.

Pure functions over plain numbers, shared by the imagine-servo skill (its step result), the
evaluation tables and the flight plots, so every flight and every table report the same:

- ``final_pe``: the photometric error at the subgoal's last step; ``min_pe`` its lowest;
- ``steps``: control steps spent on the subgoal, ``duration_s`` their time (the robot clock);
- ``reached``: the error fell under ``eps_phi`` (the subgoal converged, not ran out of steps);
- ``rise_fall``: the sum of the error's increases over the sum of its decreases, step to step
  (0 for a monotone descent, 1 for an error that ends where it began after swinging);
- ``max_speed_jump_m_s``: the largest change of the commanded translational velocity between
  two successive steps (before the governor's slew limit smooths it);
- ``mean_speed_m_s``: the mean commanded translational speed.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np


def rise_fall_ratio(pe: Sequence[float]) -> float:
    """Sum of the increases of ``pe`` over the sum of its decreases (NaN with fewer than two
    finite values; inf when it never decreases but rises)."""
    x = np.asarray([p for p in pe if math.isfinite(p)], dtype=np.float64)
    if x.size < 2:
        return math.nan
    d = np.diff(x)
    rise, fall = float(d[d > 0].sum()), float(-d[d < 0].sum())
    if fall == 0.0:
        return 0.0 if rise == 0.0 else math.inf
    return rise / fall


def max_step_change(v: Sequence[Sequence[float]]) -> float:
    """The largest Euclidean change between successive rows of ``v`` (0 for < 2 rows)."""
    a = np.asarray(v, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(a, axis=0), axis=1).max())


@dataclass(frozen=True)
class SubgoalServo:
    """The convergence of one subgoal's servo (see the module doc)."""

    subgoal: int
    steps: int
    duration_s: float
    first_pe: float
    final_pe: float
    min_pe: float
    reached: bool
    rise_fall: float
    max_speed_jump_m_s: float
    mean_speed_m_s: float

    def to_json(self) -> dict[str, Any]:
        return _finite_json(self)

    @classmethod
    def from_json(cls, d: Mapping[str, Any]) -> SubgoalServo:
        """Back from :meth:`to_json` (None is NaN again)."""
        fields: dict[str, Any] = {k: (math.nan if v is None else v) for k, v in d.items()}
        return cls(**fields)


def _finite_json(obj: Any) -> dict[str, Any]:
    """A dataclass's fields as JSON, non-finite floats as None."""
    return {
        k: (None if isinstance(v, float) and not math.isfinite(v) else v)
        for k, v in asdict(obj).items()
    }


def subgoal_servo(
    subgoal: int,
    pe: Sequence[float],
    v_m_s: Sequence[Sequence[float]],
    t_s: Sequence[float],
    eps_phi: float,
) -> SubgoalServo:
    """Figures of one subgoal from its per-step errors, commanded velocities and times."""
    if not (len(pe) == len(v_m_s) == len(t_s)):
        raise ValueError(
            f"subgoal_servo: pe, v_m_s and t_s differ in length ({len(pe)}, {len(v_m_s)}, "
            f"{len(t_s)})"
        )
    if not pe:
        nan = math.nan
        return SubgoalServo(subgoal, 0, 0.0, nan, nan, nan, False, nan, 0.0, 0.0)
    speeds = np.linalg.norm(np.asarray(v_m_s, dtype=np.float64).reshape(len(pe), -1), axis=1)
    # a step's time runs until the next step; the last step's is the median step time
    dt = float(np.median(np.diff(t_s))) if len(t_s) > 1 else 0.0
    return SubgoalServo(
        subgoal=int(subgoal),
        steps=len(pe),
        duration_s=float(t_s[-1] - t_s[0]) + dt,
        first_pe=float(pe[0]),
        final_pe=float(pe[-1]),
        min_pe=float(min(pe)),
        reached=bool(pe[-1] < eps_phi),
        rise_fall=rise_fall_ratio(pe),
        max_speed_jump_m_s=max_step_change(v_m_s),
        mean_speed_m_s=float(speeds.mean()),
    )


def from_servo_records(records: Iterable[Mapping[str, Any]], eps_phi: float) -> list[SubgoalServo]:
    """Per-subgoal figures from a flight log's ``servo`` records (``subgoal``,
    ``photometric_error``, ``v_m_s``, ``t_s``), in subgoal order."""
    by: dict[int, list[Mapping[str, Any]]] = {}
    for r in records:
        by.setdefault(int(r["subgoal"]), []).append(r)
    return [
        subgoal_servo(
            k,
            [float(r["photometric_error"]) for r in rs],
            [list(r["v_m_s"]) for r in rs],
            [float(r["t_s"]) for r in rs],
            eps_phi,
        )
        for k, rs in sorted(by.items())
    ]


@dataclass(frozen=True)
class ServoSummary:
    """The subgoals of one or many flights, summed up for a table row."""

    subgoals: int
    reached_share: float  # of subgoals whose error fell under eps_phi
    median_final_pe: float
    median_rise_fall: float
    max_speed_jump_m_s: float
    mean_servo_s: float  # per flight: the time spent servoing, all subgoals together

    def to_json(self) -> dict[str, Any]:
        return _finite_json(self)


def summarise(flights: Sequence[Sequence[SubgoalServo]]) -> ServoSummary:
    """One row over flights (each a list of its subgoals); NaN where nothing was servoed."""
    subs = [s for f in flights for s in f if s.steps > 0]
    if not subs:
        nan = math.nan
        return ServoSummary(0, nan, nan, nan, nan, nan)
    rf = [s.rise_fall for s in subs if math.isfinite(s.rise_fall)]
    return ServoSummary(
        subgoals=len(subs),
        reached_share=sum(s.reached for s in subs) / len(subs),
        median_final_pe=float(np.median([s.final_pe for s in subs])),
        median_rise_fall=float(np.median(rf)) if rf else math.nan,
        max_speed_jump_m_s=max(s.max_speed_jump_m_s for s in subs),
        mean_servo_s=float(np.mean([sum(s.duration_s for s in f) for f in flights if f])),
    )
