"""The seeded fault schedule: which faults a mission meets, when, and how bad.

Pure: a plan depends only on (seed, mission index). Offsets are wall seconds after the
mission started; faults of one mission never overlap (each ends before the next starts),
so every effect in the logs has one cause. Kinds (:data:`FAULT_KINDS`):

- ``camera_dropout``: no frame reaches the app for ``duration_s``.
- ``foresight_delay``: every subgoal asked for in the window comes ``delay_s`` late;
  ``never: true`` means it never comes (the skill's foresight deadline ends it).
- ``link_cut``: nothing passes the MAVLink link, either way, for ``duration_s``.
- ``link_degrade``: for ``duration_s``, loss, reordering and duplication on the link.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

FAULT_KINDS: tuple[str, ...] = ("camera_dropout", "foresight_delay", "link_cut", "link_degrade")
LINK_FAULTS = frozenset({"link_cut", "link_degrade"})


@dataclass(frozen=True)
class Fault:
    kind: str
    offset_s: float  # wall seconds after the mission's start
    duration_s: float
    params: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.kind not in FAULT_KINDS:
            raise ValueError(f"Fault.kind: expected one of {FAULT_KINDS}, got {self.kind!r}")
        if not (self.offset_s >= 0 and self.duration_s > 0):
            raise ValueError(
                f"Fault: offset_s >= 0 and duration_s > 0, got {self.offset_s!r}, {self.duration_s!r}"
            )

    def to_json(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "offset_s": self.offset_s,
            "duration_s": self.duration_s,
            **self.params,
        }


@dataclass(frozen=True)
class ScheduleConfig:
    """How often and how hard: the defaults make most missions meet two or three faults."""

    clean_p: float = 0.2  # a mission without any fault (shows the clean path still works)
    first_s: float = 4.0  # no fault before this (connect, arm)
    mean_gap_s: float = 9.0  # exponential gaps between faults
    horizon_s: float = 150.0  # no fault planned after this (missions end sooner)
    weights: tuple[float, ...] = (0.3, 0.25, 0.25, 0.2)  # per FAULT_KINDS
    camera_s: tuple[float, float] = (0.3, 2.5)
    foresight_delay_s: tuple[float, float] = (0.5, 3.0)
    foresight_never_p: float = 0.3
    foresight_window_s: tuple[float, float] = (4.0, 12.0)
    short_cut_s: tuple[float, float] = (0.15, 0.8)
    long_cut_s: tuple[float, float] = (1.0, 3.0)
    long_cut_p: float = 0.4
    degrade_s: tuple[float, float] = (3.0, 10.0)
    loss_p: tuple[float, float] = (0.01, 0.06)
    reorder_p: tuple[float, float] = (0.05, 0.25)
    reorder_delay_s: tuple[float, float] = (0.005, 0.06)
    duplicate_p: tuple[float, float] = (0.01, 0.08)

    def __post_init__(self) -> None:
        if len(self.weights) != len(FAULT_KINDS) or min(self.weights) < 0 or sum(self.weights) <= 0:
            raise ValueError(
                f"ScheduleConfig.weights: {len(FAULT_KINDS)} non-negative numbers, not all 0; got {self.weights!r}"
            )
        if not 0.0 <= self.clean_p <= 1.0:
            raise ValueError(f"ScheduleConfig.clean_p: expected [0, 1], got {self.clean_p!r}")
        if not self.mean_gap_s > 0:
            raise ValueError(f"ScheduleConfig.mean_gap_s: must be > 0, got {self.mean_gap_s!r}")


def plan_faults(seed: int, mission: int, config: ScheduleConfig | None = None) -> list[Fault]:
    """The faults of mission ``mission`` of the soak with ``seed``, in time order."""
    cfg = config or ScheduleConfig()
    rng = np.random.default_rng([seed, mission, 11])
    if rng.random() < cfg.clean_p:
        return []
    weights = np.asarray(cfg.weights, dtype=float)
    weights = weights / weights.sum()
    faults: list[Fault] = []
    t = cfg.first_s + float(rng.exponential(cfg.mean_gap_s / 2))
    while t < cfg.horizon_s:
        kind = str(rng.choice(FAULT_KINDS, p=weights))
        fault = _DRAW[kind](t, rng, cfg)
        faults.append(fault)
        t = fault.offset_s + fault.duration_s + float(rng.exponential(cfg.mean_gap_s))
    return faults


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    return float(rng.uniform(bounds[0], bounds[1]))


def _camera_dropout(t: float, rng: np.random.Generator, cfg: ScheduleConfig) -> Fault:
    return Fault("camera_dropout", t, _uniform(rng, cfg.camera_s))


def _foresight_delay(t: float, rng: np.random.Generator, cfg: ScheduleConfig) -> Fault:
    never = bool(rng.random() < cfg.foresight_never_p)
    return Fault(
        "foresight_delay",
        t,
        _uniform(rng, cfg.foresight_window_s),
        {"delay_s": None if never else _uniform(rng, cfg.foresight_delay_s), "never": never},
    )


def _link_cut(t: float, rng: np.random.Generator, cfg: ScheduleConfig) -> Fault:
    long = bool(rng.random() < cfg.long_cut_p)
    return Fault("link_cut", t, _uniform(rng, cfg.long_cut_s if long else cfg.short_cut_s))


def _link_degrade(t: float, rng: np.random.Generator, cfg: ScheduleConfig) -> Fault:
    return Fault(
        "link_degrade",
        t,
        _uniform(rng, cfg.degrade_s),
        {
            "loss_p": _uniform(rng, cfg.loss_p),
            "reorder_p": _uniform(rng, cfg.reorder_p),
            "reorder_delay_s": list(cfg.reorder_delay_s),
            "duplicate_p": _uniform(rng, cfg.duplicate_p),
        },
    )


_DRAW: dict[str, Callable[[float, np.random.Generator, ScheduleConfig], Fault]] = {
    "camera_dropout": _camera_dropout,
    "foresight_delay": _foresight_delay,
    "link_cut": _link_cut,
    "link_degrade": _link_degrade,
}
