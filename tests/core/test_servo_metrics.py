"""Convergence figures of a servo (i2s_flight.servo.metrics)."""

from __future__ import annotations

import math

import pytest

from i2s_flight.servo.metrics import (
    from_servo_records,
    max_step_change,
    rise_fall_ratio,
    subgoal_servo,
    summarise,
)


def test_rise_fall_ratio() -> None:
    assert rise_fall_ratio([5, 4, 3, 1]) == 0.0  # a monotone descent
    assert rise_fall_ratio([3, 1, 2, 0]) == pytest.approx(1 / 4)  # rose 1, fell 2 + 2
    assert rise_fall_ratio([1, 3, 1]) == pytest.approx(1.0)  # ends where it began
    assert rise_fall_ratio([1, 2]) == math.inf
    assert math.isnan(rise_fall_ratio([1.0]))
    assert rise_fall_ratio([4, float("nan"), 2]) == 0.0  # non-finite steps are skipped


def test_max_step_change() -> None:
    assert max_step_change([[0, 0, 0], [0.3, 0.4, 0], [0.3, 0.4, 0]]) == pytest.approx(0.5)
    assert max_step_change([[1, 2, 3]]) == 0.0


def test_subgoal_servo_figures() -> None:
    pe = [3000.0, 2000.0, 2500.0, 600.0]
    v = [[0.1, 0, 0], [0.3, 0, 0], [0.2, 0, 0], [0.0, 0, 0]]
    t = [1.0, 1.1, 1.2, 1.3]
    s = subgoal_servo(2, pe, v, t, eps_phi=650)
    assert (s.subgoal, s.steps, s.reached) == (2, 4, True)
    assert s.duration_s == pytest.approx(0.4)
    assert (s.first_pe, s.final_pe, s.min_pe) == (3000.0, 600.0, 600.0)
    assert s.rise_fall == pytest.approx(500 / (1000 + 1900))
    assert s.max_speed_jump_m_s == pytest.approx(0.2)
    assert s.mean_speed_m_s == pytest.approx(0.15)
    assert not subgoal_servo(0, pe, v, t, eps_phi=500).reached
    with pytest.raises(ValueError, match="differ in length"):
        subgoal_servo(0, pe, v[:2], t, 650)
    empty = subgoal_servo(0, [], [], [], 650)
    assert empty.steps == 0 and empty.to_json()["final_pe"] is None


def test_from_log_records_and_summary() -> None:
    recs = [
        {"subgoal": k, "photometric_error": pe, "v_m_s": [0.1, 0, 0], "t_s": t}
        for k, pe, t in [(1, 900, 2.0), (0, 3000, 0.0), (0, 500, 0.1), (1, 800, 2.1), (1, 700, 2.2)]
    ]
    subs = from_servo_records(recs, eps_phi=650)
    assert [s.subgoal for s in subs] == [0, 1]
    assert [s.steps for s in subs] == [2, 3]
    assert [s.reached for s in subs] == [True, False]
    row = summarise([subs, subs[:1]])
    assert row.subgoals == 3
    assert row.reached_share == pytest.approx(2 / 3)
    assert row.median_final_pe == 500.0
    assert row.mean_servo_s == pytest.approx(((0.2 + 0.3) + 0.2) / 2)
    assert summarise([]).subgoals == 0
