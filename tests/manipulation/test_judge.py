"""The success test and the expert path, pure functions (no simulator)."""

from __future__ import annotations

import numpy as np
import pytest

from i2s_flight.frames import make_transform, matrix_to_quat
from manipulation.expert import ExpertPath, pbvs_twist
from manipulation.judge import EpisodeJudge, verdict
from manipulation.poses import T_from_list, T_to_list, quat_distance, rotvec_to_matrix


def _T(rotvec: list[float], p: list[float]) -> np.ndarray:
    return make_transform(rotvec_to_matrix(np.array(rotvec)), np.array(p))


G = _T([0.3, -0.2, 1.0], [0.4, 0.1, 0.2])


def test_quaternion_distance_is_sign_blind_and_half_the_angle() -> None:
    q = matrix_to_quat(rotvec_to_matrix(np.array([0.0, 0.0, 0.05])))
    assert quat_distance(q, -q) == 0.0
    ref = np.array([1.0, 0.0, 0.0, 0.0])
    assert quat_distance(q, ref) == pytest.approx(2 * np.sin(0.05 / 4), rel=1e-9)


@pytest.mark.parametrize(
    ("dp", "angle", "status"),
    [
        (0.029, 0.0, "reached"),
        (0.031, 0.0, "running"),
        (0.0, 4 * np.arcsin(0.0149), "reached"),  # |q - q*| = 0.0298
        (0.0, 4 * np.arcsin(0.0151), "running"),  # |q - q*| = 0.0302
    ],
)
def test_thresholds_are_the_papers(dp: float, angle: float, status: str) -> None:
    T = G @ _T([0.0, angle, 0.0], [0.0, 0.0, 0.0])
    T[:3, 3] += np.array([dp, 0.0, 0.0])
    assert verdict(T, G).status == status


def test_collision_is_sticky_for_the_episode() -> None:
    j = EpisodeJudge(G)
    assert j.update(G, 0.0).status == "reached" and j.first_reached_s == 0.0
    j.add_contacts(["table"])
    assert j.update(G, 1.0).to_json() == {
        "status": "collision",
        "lin_err_m": 0.0,
        "rot_err": 0.0,
        "contacts": ["table"],
    }
    j.add_contacts([])
    assert j.update(G).status == "collision"
    j.reset(G)
    assert j.update(G).status == "reached"
    with pytest.raises(ValueError, match="T_base_cam"):
        verdict(np.zeros((4, 4)), G)


def test_expert_path_ends_and_even_spacing() -> None:
    S = _T([0.0, 0.2, 0.0], [0.6, -0.1, 0.45])
    path = ExpertPath(S, G)
    poses = path.poses(5)
    np.testing.assert_allclose(poses[0], S, atol=1e-12)
    np.testing.assert_allclose(poses[-1], G, atol=1e-12)
    steps = [np.linalg.norm(b[:3, 3] - a[:3, 3]) for a, b in zip(poses, poses[1:], strict=False)]
    np.testing.assert_allclose(steps, path.length_m / 4, rtol=1e-9)
    angles = [
        quat_distance(matrix_to_quat(a[:3, :3]), matrix_to_quat(b[:3, :3]))
        for a, b in zip(poses, poses[1:], strict=False)
    ]
    np.testing.assert_allclose(angles, angles[0], rtol=1e-6)
    np.testing.assert_allclose(path.pose_at(2.0), G, atol=1e-12)  # clipped
    with pytest.raises(ValueError, match="n must be >= 2"):
        path.poses(1)


def test_pbvs_points_at_the_goal_and_saturates() -> None:
    S = _T([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    T_goal = _T([0.0, 0.0, 0.1], [0.0, 0.0, 1.0])
    v = pbvs_twist(S, T_goal, gain=1.0, v_max_m_s=0.15, w_max_rad_s=0.6)
    np.testing.assert_allclose(v, [0.0, 0.0, 0.15, 0.0, 0.0, 0.1], atol=1e-12)
    assert np.all(pbvs_twist(G, G) == 0)


def test_wire_form_round_trips_and_names_bad_values() -> None:
    assert np.array_equal(T_from_list(T_to_list(G)), G)
    with pytest.raises(ValueError, match="T_base_cam_goal: expected 16 floats"):
        T_from_list([0.0] * 12, "T_base_cam_goal")
