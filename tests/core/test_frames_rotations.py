"""The one set of rotation helpers (i2s_flight.frames), checked against each other and
against definitions that do not share their code."""

from __future__ import annotations

import math

import numpy as np
import pytest

from i2s_flight.frames import (
    euler_to_matrix,
    matrix_to_quat,
    matrix_to_rotvec,
    quat_distance,
    quat_to_matrix,
    rotation_angle_deg,
    rotvec_to_matrix,
    se3_exp,
    slerp,
    yaw_matrix,
)

RNG = np.random.default_rng(7)
ROTVECS = [RNG.normal(size=3) * s for s in (1e-13, 1e-6, 0.3, 1.0, 3.0)]


def _expm(A: np.ndarray) -> np.ndarray:
    """Matrix exponential by its series (enough terms for |A| <= pi)."""
    out, term = np.eye(A.shape[0]), np.eye(A.shape[0])
    for k in range(1, 40):
        term = term @ A / k
        out = out + term
    return out


def _hat(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


@pytest.mark.parametrize("w", ROTVECS)
def test_rodrigues_is_the_exponential_and_round_trips(w: np.ndarray) -> None:
    w = w if np.linalg.norm(w) < math.pi else w / np.linalg.norm(w) * 3.0
    R = rotvec_to_matrix(w)
    np.testing.assert_allclose(R, _expm(_hat(w)), atol=1e-12)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(
        matrix_to_rotvec(R), w if np.linalg.norm(w) > 1e-12 else 0 * w, atol=1e-9
    )
    assert rotation_angle_deg(R) == pytest.approx(math.degrees(np.linalg.norm(w)), abs=1e-6)


def test_se3_exp_is_the_exponential_of_the_twist() -> None:
    xi = np.array([0.3, -0.2, 0.5, 0.4, -0.1, 0.7])
    A = np.zeros((4, 4))
    A[:3, :3], A[:3, 3] = _hat(xi[3:]), xi[:3]
    np.testing.assert_allclose(se3_exp(xi), _expm(A), atol=1e-12)


def test_yaw_matrix_is_eulers_yaw_bit_for_bit() -> None:
    for yaw in np.linspace(-4.0, 4.0, 101):
        assert np.array_equal(yaw_matrix(float(yaw)), euler_to_matrix(0.0, 0.0, float(yaw)))


def test_slerp_halfway_is_half_the_rotation_and_distance_is_sign_blind() -> None:
    q0 = matrix_to_quat(np.eye(3))
    q1 = matrix_to_quat(rotvec_to_matrix(np.array([0.0, 0.0, 1.2])))
    half = quat_to_matrix(slerp(q0, q1, 0.5))
    np.testing.assert_allclose(half, rotvec_to_matrix(np.array([0.0, 0.0, 0.6])), atol=1e-12)
    assert quat_distance(q1, -q1) == 0.0
    assert quat_distance(q0, q1) == pytest.approx(np.linalg.norm(q0 - q1))
