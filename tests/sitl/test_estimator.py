"""The strict shim reports an estimate, not the truth (issue 16, "What" 2; sitl/estimator.py).

A real PX4 reported a position up to 1.2 m from SIH's truth and drifted 0.3-1.4 m in a 3 s
hold. The strict shim's LOCAL_POSITION_NED (over a real socket) differs from the truth by a
bounded drift and altitude noise, and its position hold tracks the estimate, so the true
vehicle wanders while the reported one stays put. ``ideal`` reports the truth exactly; the
same seed draws the same error. MAVLink instances 71-72 (tests/sitl).
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from sitl.estimator import EstimatorError, EstimatorNoise
from sitl.realism import ESTIMATOR_DEFAULTS, Realism
from sitl.vehicle import ControlTarget
from tests.sitl._mav_client import make_sim, running

MAV_RESULT_ACCEPTED = 0


def _hold_samples(ideal: bool, instance: int) -> tuple[np.ndarray, np.ndarray, float]:
    """(reported - true) per sample, the true positions, and the bound: take off, let PX4's
    HOLD fly 8 s of sim time, read LOCAL_POSITION_NED beside the truth."""
    sim = make_sim(instance, ideal=ideal, prearm_s=0.0, seed=196)
    diffs, truths = [], []
    with running(sim) as c:
        m = c.m
        assert c.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0) == MAV_RESULT_ACCEPTED
        assert c.command(m.MAV_CMD_NAV_TAKEOFF) == MAV_RESULT_ACCEPTED
        c.wait("HEARTBEAT", lambda h: c.custom_mode(h) == (4, 3), timeout_s=10.0)
        t0 = c.position().time_boot_ms
        while True:
            p = c.position()
            truth = sim.vehicle.state.p_ned_m.copy()  # within a tick or two of p
            diffs.append(np.array([p.x, p.y, p.z]) - truth)
            truths.append(truth)
            if p.time_boot_ms - t0 >= 8000:
                break
            time.sleep(0.05)
    return np.array(diffs), np.array(truths), sim.estimator.noise.max_xy_m


@pytest.mark.parametrize("instance", [71])
def test_the_strict_shim_reports_a_drifting_estimate_and_its_hold_follows_it(
    instance: int,
) -> None:
    diffs, truths, bound_m = _hold_samples(ideal=False, instance=instance)
    horiz = np.hypot(diffs[:, 0], diffs[:, 1])
    assert horiz.max() > 0.2, horiz.max()  # seed 196: the estimate is well off the truth
    assert horiz.max() <= bound_m + 0.05  # bounded (plus a tick of latency)
    assert 0.005 < np.std(diffs[:, 2]) < 0.15  # altitude noise: small, not zero
    # The hold is on the estimate: the true vehicle wanders, by the estimate's change.
    true_wander_m = float(np.ptp(truths[:, 0]) + np.ptp(truths[:, 1]))
    assert true_wander_m > 0.1, true_wander_m


@pytest.mark.parametrize("instance", [72])
def test_the_ideal_shim_reports_the_truth(instance: int) -> None:
    diffs, truths, _ = _hold_samples(ideal=True, instance=instance)
    assert np.abs(diffs).max() < 0.02  # the truth, within the read's latency in a hold
    assert float(np.ptp(truths[:, 0]) + np.ptp(truths[:, 1])) < 0.02


def _run(noise: EstimatorNoise, seed: int, seconds: float) -> list[list[float]]:
    est = EstimatorError(noise, seed, 1.0 / 250.0)
    out = []
    for i in range(int(seconds * 250)):
        est.step()
        if i % 25 == 0:
            out.append(list(est.e_m))
    return out


def test_the_error_is_drawn_from_the_seed_and_bounded() -> None:
    a, b = _run(ESTIMATOR_DEFAULTS, 3, 60.0), _run(ESTIMATOR_DEFAULTS, 3, 60.0)
    assert a == b  # bit-identical per seed: lockstep flights stay reproducible
    assert a != _run(ESTIMATOR_DEFAULTS, 4, 60.0)
    tight = EstimatorNoise(drift_sigma_m_s=1.0, max_xy_m=0.4, alt_sigma_m=0.05)
    assert max(math.hypot(e[0], e[1]) for e in _run(tight, 3, 60.0)) <= 0.4 + 1e-9


def test_strict_has_the_defaults_ideal_none_and_setpoints_move_into_the_truth() -> None:
    assert Realism.for_sim("px4", 1).estimator == ESTIMATOR_DEFAULTS
    assert Realism.for_sim("ardupilot", 1).estimator == ESTIMATOR_DEFAULTS
    assert not Realism.for_sim("px4", 1, ideal=True).estimator.enabled
    est = EstimatorError(ESTIMATOR_DEFAULTS, 5, 1.0 / 250.0)
    for _ in range(2500):
        est.step()
    sp = ControlTarget(
        mode="setpoint",
        p_ned_m=np.array([1.0, 2.0, math.nan]),
        v_ned_m_s=np.array([0.0, 0.0, -0.5]),
    )
    moved = est.to_truth(sp)
    assert np.allclose(moved.p_ned_m[:2], [1.0 - est.e_m[0], 2.0 - est.e_m[1]])
    assert math.isnan(moved.p_ned_m[2])  # not controlled stays not controlled
    assert np.all(moved.v_ned_m_s == sp.v_ned_m_s)  # the velocity estimate is the truth's
    assert np.all(sp.p_ned_m[:2] == [1.0, 2.0])  # the commander's own target is untouched
    rates = ControlTarget.rates(np.zeros(3), 0.5)
    assert est.to_truth(rates) is rates
    with pytest.raises(ValueError, match="pull_tau_s"):
        EstimatorNoise(pull_tau_s=0.0)
