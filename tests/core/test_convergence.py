"""Convergence / divergence monitor."""

from __future__ import annotations

import pytest

from i2s_flight.servo.convergence import ConvergenceMonitor, ServoStatus, is_converged


def test_is_converged() -> None:
    assert is_converged(499.0, 500.0)
    assert not is_converged(500.0, 500.0)
    assert not is_converged(float("nan"), 500.0)


def test_converges_on_a_decreasing_error_and_sticks() -> None:
    m = ConvergenceMonitor(threshold=300.0, window=5)
    statuses = [m.update(pe) for pe in (4000, 2500, 1500, 900, 600, 400, 290)]
    assert statuses[:-1] == [ServoStatus.RUNNING] * 6
    assert statuses[-1] is ServoStatus.CONVERGED and "290" in m.reason
    assert m.update(5000) is ServoStatus.CONVERGED  # terminal until reset
    m.reset()
    assert m.status is ServoStatus.RUNNING and m.steps == 0


def test_a_stalled_error_diverges_after_the_window() -> None:
    m = ConvergenceMonitor(threshold=300.0, window=5, min_rel_decrease=0.01)
    seq = [3000, 2000, 1500] + [1500 + (i % 2) * 10 for i in range(8)]
    statuses = [m.update(pe) for pe in seq]
    # best 1500 at index 2; indices 3..7 (one window) bring nothing better
    assert statuses.index(ServoStatus.DIVERGED) == 7
    assert "no progress" in m.reason


def test_slow_but_steady_progress_keeps_running() -> None:
    m = ConvergenceMonitor(threshold=10.0, window=5, min_rel_decrease=0.01)
    pe = 4000.0
    for _ in range(100):
        pe *= 0.99  # 1 % per step: 5 % per window
        assert m.update(pe) is ServoStatus.RUNNING


def test_runaway_and_nan_diverge() -> None:
    m = ConvergenceMonitor(threshold=100.0, window=10, max_growth=2.0)
    m.update(1000.0)
    assert m.update(2500.0) is ServoStatus.DIVERGED and "grew" in m.reason
    m = ConvergenceMonitor()
    assert m.update(float("nan")) is ServoStatus.DIVERGED


@pytest.mark.parametrize(
    "kw", [{"threshold": 0.0}, {"window": 0}, {"min_rel_decrease": 1.0}, {"max_growth": 1.0}]
)
def test_bad_settings(kw: dict[str, float]) -> None:
    with pytest.raises(ValueError, match=next(iter(kw))):
        ConvergenceMonitor(**kw)  # type: ignore[arg-type]
