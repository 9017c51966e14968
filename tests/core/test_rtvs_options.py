"""RTVS's departures measured in docs/servo.md: the exact minimiser in place of the
directional network (``selection="lsq"``) and MPC's move suppression (``delta_weight``)."""

from __future__ import annotations

import numpy as np
import pytest

from i2s_flight.servo.base import ServoObservation
from i2s_flight.servo.rtvs import RTVS
from tests.core._vision import frame_at
from tests.core.test_rtvs import K, _room_obs


def test_selection_lsq_is_the_quadratics_minimiser_in_the_action_box() -> None:
    from i2s_flight.servo.directional_net import QuadraticLoss, exact_minimiser

    # Inside the box: exactly G^-1 b / h, which no other action beats.
    G = np.array([[2.0, 0.3], [0.3, 1.0]])
    loss = QuadraticLoss(G, np.array([0.4, -0.2]), 1.0, 2.0)
    a = exact_minimiser(loss)
    np.testing.assert_allclose(a, np.linalg.solve(G, loss.b) / 2.0)
    rng = np.random.default_rng(0)
    others = a[None, :] + rng.normal(0.0, 0.05, size=(200, 2))
    assert float(loss(a[None, :])[0]) <= float(loss(others).min())
    # Outside it: scaled back along its own direction (a clip per axis would turn it).
    far = QuadraticLoss(np.eye(2) * 1e-3, np.array([0.4, -0.1]), 1.0, 1.0)
    a_far = exact_minimiser(far)
    assert np.max(np.abs(a_far)) == pytest.approx(1.0)
    assert a_far[1] / a_far[0] == pytest.approx(-0.25)
    # In a step: deterministic, no network trained, the diagnostic minimiser's loss.
    _, obs = _room_obs()
    ctrl = RTVS(seed=4, selection="lsq")
    theta = ctrl.net.theta.copy()
    out = ctrl.step(obs)
    np.testing.assert_array_equal(ctrl.net.theta, theta)
    assert out.info["loss_best"] <= out.info["loss_lsq"] + 1e-9
    again = RTVS(seed=9, selection="lsq").step(obs)
    np.testing.assert_array_equal(again.twist.as_vector(), out.twist.as_vector())


def test_delta_weight_holds_the_command_near_the_last_one() -> None:
    """MPC's move suppression: a subgoal that jumps sideways turns the command less, the
    heavier the weight on its change, and with no weight the law is today's."""
    _, obs = _room_obs()
    goal = frame_at(np.array([-0.3, 0.05, 0.2]), K=K)  # another subgoal, far to the left
    other = ServoObservation(current=obs.current, goal_rgb=goal.rgb, previous=obs.previous)
    changes = []
    for w in (0.0, 5.0, 100.0):
        ctrl = RTVS(seed=4, selection="lsq", delta_weight=w)
        first = ctrl.step(obs).twist.as_vector()
        second = ctrl.step(other).twist.as_vector()
        changes.append(float(np.linalg.norm(second - first)))
    assert changes[0] > changes[1] > changes[2]
    assert changes[2] < 0.5 * changes[0]
    plain = RTVS(seed=4, selection="lsq")
    np.testing.assert_array_equal(
        RTVS(seed=4, selection="lsq", delta_weight=0.0).step(obs).twist.as_vector(),
        plain.step(obs).twist.as_vector(),
    )
    with pytest.raises(ValueError, match="delta_weight"):
        RTVS(delta_weight=-1.0)
