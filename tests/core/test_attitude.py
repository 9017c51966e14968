"""A multirotor's tilt in the servo's images (i2s_flight.servo.attitude, .horizon, MotionDepth)."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from i2s_flight.frames import CameraMount, euler_to_matrix, rotation_homography
from i2s_flight.servo.attitude import (
    camera_motion,
    check_rotation,
    goal_tilt_rotation,
    levelled,
)
from i2s_flight.servo.depth import MotionDepth, make_depth, motion_depth
from i2s_flight.servo.horizon import carry_on
from i2s_flight.servo.rtvs import fast_photometric_error
from i2s_flight.types import Intrinsics

K = Intrinsics(fx=64.0, fy=64.0, cx=64.0, cy=64.0, width=128, height=128)


def _texture(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 255, size=(16, 16, 3), dtype=np.uint8)
    return cv2.resize(small, (128, 128), interpolation=cv2.INTER_CUBIC)


def test_goal_tilt_is_the_camera_rotation_between_the_tilts() -> None:
    R_bc = CameraMount().T_body_cam[:3, :3]
    pitch = euler_to_matrix(0.0, np.radians(4.0), 0.0)
    # same tilt: nothing to take out
    assert np.allclose(goal_tilt_rotation(pitch, pitch, R_bc), np.eye(3))
    # a level goal seen from a pitched body: the rotation about the camera's x axis
    R = goal_tilt_rotation(pitch, np.eye(3), R_bc)
    angle = np.degrees(np.arccos((np.trace(R) - 1) / 2))
    assert angle == pytest.approx(4.0, abs=1e-6)
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    assert abs(axis[0]) > 0.99 * np.linalg.norm(axis)  # camera x: right


def test_levelled_undoes_a_pure_rotation() -> None:
    goal = _texture()
    R_cur_goal = euler_to_matrix(np.radians(1.5), np.radians(-1.0), 0.0)
    # the current camera is rotated: a goal pixel p is at H p in the current image
    H = rotation_homography(K, R_cur_goal)
    cur = cv2.warpPerspective(goal, H, (128, 128), flags=cv2.INTER_LINEAR)
    inner = (slice(12, -12), slice(12, -12))
    raw = fast_photometric_error(cur[inner].copy(), goal[inner].copy())
    lev = fast_photometric_error(levelled(cur, K, R_cur_goal)[inner].copy(), goal[inner].copy())
    assert lev < 0.05 * raw
    assert np.array_equal(levelled(goal, K, np.eye(3)), goal)


def test_camera_motion_between_poses() -> None:
    T_prev, T_cur = np.eye(4), np.eye(4)
    T_cur[:3, :3] = euler_to_matrix(0.0, 0.0, 0.3)
    T_cur[:3, 3] = [1.0, 2.0, 0.0]
    R_prev_cur, c = camera_motion(T_prev, T_cur)
    assert np.allclose(R_prev_cur, T_cur[:3, :3])
    assert np.allclose(T_cur[:3, :3] @ c + T_cur[:3, 3], [0.0, 0.0, 0.0])


def test_check_rotation() -> None:
    assert check_rotation("R", None) is None
    with pytest.raises(ValueError, match="R: not a proper rotation"):
        check_rotation("R", np.diag([1.0, 1.0, -1.0]))


def _flow_of_motion(x, y, z, c):  # type: ignore[no-untyped-def]
    """Exact normalised flow current -> previous of points (x, y, z) for a previous camera
    centre c (same orientation)."""
    X = np.stack([x * z, y * z, z], axis=1) - c
    return np.stack([X[:, 0] / X[:, 2] - x, X[:, 1] / X[:, 2] - y], axis=1)


def test_motion_depth_recovers_depth_from_a_known_translation() -> None:
    rng = np.random.default_rng(1)
    x, y = rng.uniform(-0.9, 0.9, 200), rng.uniform(-0.9, 0.9, 200)
    z = rng.uniform(1.0, 6.0, 200)
    for c in (np.array([0.0, 0.0, -0.1]), np.array([0.05, -0.02, -0.03])):
        est, ok = motion_depth(x, y, _flow_of_motion(x, y, z, c), c)
        assert ok.mean() > 0.6
        assert np.allclose(est[ok], z[ok], rtol=1e-9)
    # no motion: nothing observed
    est, ok = motion_depth(x, y, np.zeros((200, 2)), np.zeros(3))
    assert not ok.any() and np.isnan(est).all()


def test_motion_depth_running_estimate() -> None:
    d = make_depth("motion", fallback_m=2.5, gain=0.5)
    assert isinstance(d, MotionDepth)
    assert np.allclose(d(10), 2.5)  # nothing seen yet
    rng = np.random.default_rng(2)
    x, y = rng.uniform(-0.9, 0.9, 100), rng.uniform(-0.9, 0.9, 100)
    z = np.full(100, 4.0)
    c = np.array([0.03, 0.0, -0.05])
    first = d.update(x, y, _flow_of_motion(x, y, z, c), c)
    assert np.median(first) == pytest.approx(4.0, rel=1e-6)
    second = d.update(x, y, _flow_of_motion(x, y, np.full(100, 2.0), c), c)
    assert np.median(second) == pytest.approx(3.0, rel=1e-6)  # half way
    d.reset()
    assert np.allclose(d(100), 2.5)
    with pytest.raises(ValueError, match="motion.gain"):
        MotionDepth(gain=0.0)


def test_carry_on_brakes_for_the_motion_under_way() -> None:
    rng = np.random.default_rng(3)
    A = rng.normal(size=(60, 4))
    a_now = np.array([0.5, -0.2, 0.1, 0.05])
    H, dt, tau = 6.0, 0.1, 0.65
    f = H * A @ a_now  # the flow that holding today's velocity over the horizon would make
    G, b, c = A.T @ A, A.T @ f, float(f @ f)
    b2, c2, h2 = carry_on(G, b, c, H, dt, tau, a_now)
    a_best = np.linalg.solve(G, b2) / h2
    assert np.allclose(a_best, a_now)  # already on the way: keep the velocity
    assert 0 < h2 < H
    # from rest, the same flow asks for more than a lag-free model would (it must catch up)
    b0, _, h0 = carry_on(G, b, c, H, dt, tau, np.zeros(4))
    assert np.allclose(b0, b) and h0 < H
    assert np.linalg.norm(np.linalg.solve(G, b0) / h0) > np.linalg.norm(a_now)
    # a vanishing lag is the plain model
    b3, c3, h3 = carry_on(G, b, c, H, dt, 1e-6, a_now)
    assert np.allclose(b3, b, rtol=1e-4) and h3 == pytest.approx(H, rel=1e-4)
    with pytest.raises(ValueError, match="tau_s"):
        carry_on(G, b, c, H, dt, 0.0, a_now)
