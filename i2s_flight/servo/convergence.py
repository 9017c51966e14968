"""Convergence (photometric error under a threshold) and divergence (no progress) detection."""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field
from enum import Enum

import numpy as np


class ServoStatus(str, Enum):
    RUNNING = "running"
    CONVERGED = "converged"
    DIVERGED = "diverged"


def is_converged(photometric_error: float, threshold: float) -> bool:
    """PE strictly below ``threshold`` (upstream: 500 RTVS/DeepMPCVS, 100 DFVS, 650 PyBullet)."""
    return bool(np.isfinite(photometric_error) and photometric_error < threshold)


@dataclass
class ConvergenceMonitor:
    """Feed one photometric error per step to :meth:`update`; it says running/converged/diverged.

    - converged: ``pe < threshold``.
    - diverged: ``pe`` is not finite; or, once ``window`` errors have been seen, the best of the
      last ``window`` is not below ``(1 - min_rel_decrease)`` times the best before them (no
      progress); or ``pe`` exceeds ``max_growth`` times the best so far (running away).
    A terminal status sticks until :meth:`reset`.
    """

    threshold: float = 500.0
    window: int = 20
    min_rel_decrease: float = 0.01
    max_growth: float = 3.0
    status: ServoStatus = ServoStatus.RUNNING
    reason: str = ""
    steps: int = 0
    _history: deque[float] = field(default_factory=deque, repr=False)
    _best_before: float = float("inf")

    def __post_init__(self) -> None:
        if not (np.isfinite(self.threshold) and self.threshold > 0):
            raise ValueError(
                f"ConvergenceMonitor.threshold: expected finite and > 0, got {self.threshold}"
            )
        if self.window < 1:
            raise ValueError(f"ConvergenceMonitor.window: expected >= 1, got {self.window}")
        if not 0.0 <= self.min_rel_decrease < 1.0:
            raise ValueError(
                f"ConvergenceMonitor.min_rel_decrease: expected in [0, 1), got {self.min_rel_decrease}"
            )
        if not self.max_growth > 1.0:
            raise ValueError(f"ConvergenceMonitor.max_growth: expected > 1, got {self.max_growth}")
        self._history = deque(maxlen=self.window)

    def reset(self) -> None:
        self.status, self.reason, self.steps = ServoStatus.RUNNING, "", 0
        self._history.clear()
        self._best_before = float("inf")

    @property
    def best(self) -> float:
        return min(self._best_before, min(self._history, default=float("inf")))

    def update(self, photometric_error: float) -> ServoStatus:
        if self.status is not ServoStatus.RUNNING:
            return self.status
        pe = float(photometric_error)
        self.steps += 1
        if not np.isfinite(pe):
            return self._stop(ServoStatus.DIVERGED, f"photometric error is {pe}")
        if pe < self.threshold:
            return self._stop(ServoStatus.CONVERGED, f"PE {pe:.1f} < {self.threshold:g}")
        best = self.best
        if np.isfinite(best) and pe > self.max_growth * best:
            return self._stop(
                ServoStatus.DIVERGED,
                f"PE {pe:.1f} grew over {self.max_growth:g}x the best {best:.1f}",
            )
        if len(self._history) == self.window:
            self._best_before = min(self._best_before, self._history[0])
        self._history.append(pe)
        if self.steps > self.window and np.isfinite(self._best_before):
            recent = min(self._history)
            if recent >= (1.0 - self.min_rel_decrease) * self._best_before:
                return self._stop(
                    ServoStatus.DIVERGED,
                    f"no progress in {self.window} steps: best recent PE {recent:.1f} vs "
                    f"{self._best_before:.1f} before",
                )
        return self.status

    def _stop(self, status: ServoStatus, reason: str) -> ServoStatus:
        self.status, self.reason = status, reason
        return status
