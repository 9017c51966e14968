"""Photometric error (exact formula, no uint8 overflow) and photometric visual servoing."""

from __future__ import annotations

import numpy as np
import pytest

from i2s_flight.flow.checks import to_gray
from i2s_flight.servo.base import CONTROLLERS, ServoObservation
from i2s_flight.servo.interaction import make_grid
from i2s_flight.servo.photometric import (
    PhotometricVS,
    gradients_at,
    luminance_interaction,
    photometric_error,
)
from i2s_flight.types import Intrinsics
from tests.core._vision import K128, cosine, frame_at, motion_pairs


def test_photometric_error_formula_without_overflow() -> None:
    a = np.zeros((4, 5, 3), np.uint8)
    b = np.full((4, 5, 3), 255, np.uint8)
    assert photometric_error(a, b) == pytest.approx(3 * 255.0**2)  # uint8 math would wrap
    assert photometric_error(b, a) == photometric_error(a, b)
    rng = np.random.default_rng(0)
    x, y = rng.integers(0, 256, (2, 16, 24, 3), dtype=np.uint8)
    d = x.astype(float) - y.astype(float)
    assert photometric_error(x, y) == pytest.approx(np.sum(d**2) / (16 * 24))
    assert photometric_error(x, x) == 0.0


@pytest.mark.parametrize(
    ("a", "b", "match"),
    [
        (np.zeros((4, 4, 3), np.uint8), np.zeros((4, 5, 3), np.uint8), "differ in size"),
        (np.zeros((4, 4, 3), np.float64), np.zeros((4, 4, 3), np.float64), "uint8"),
        (np.zeros((4, 4), np.uint8), np.zeros((4, 4), np.uint8), "HxWx3"),
        (np.zeros((0, 4, 3), np.uint8), np.zeros((0, 4, 3), np.uint8), "empty"),
    ],
)
def test_photometric_error_rejects_bad_input(a: np.ndarray, b: np.ndarray, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        photometric_error(a, b)


def test_gradients_of_a_ramp_are_exact() -> None:
    K = Intrinsics(fx=50.0, fy=40.0, cx=15.5, cy=11.5, width=32, height=24)
    v, u = np.mgrid[0:24, 0:32].astype(float)
    grey = 2.0 * u + 3.0 * v
    grid = make_grid(K, stride=2, margin_px=3)
    du, dv = gradients_at(grey, grid)
    np.testing.assert_allclose(du, 2.0)
    np.testing.assert_allclose(dv, 3.0)
    L = luminance_interaction(grey, grid, np.full(grid.n, 2.0), K)
    assert L.shape == (grid.n, 6)
    # pure x translation: L_I[:, 0] = -(Ix * -1/Z) = fx * du / Z
    np.testing.assert_allclose(L[:, 0], 50.0 * 2.0 / 2.0)


def test_luminance_interaction_predicts_the_intensity_change() -> None:
    cur = frame_at([0, 0, 0])
    dt = 1.0
    v6 = np.array([0.004, -0.003, 0.006, 0.001, 0.0015, -0.001])
    moved = frame_at(v6[:3] * dt, v6[3:] * dt)
    grid = make_grid(K128, stride=2, margin_px=10)
    assert cur.depth_m is not None
    grey = to_gray(cur.rgb).astype(float)
    L = luminance_interaction(grey, grid, grid.sample(cur.depth_m), K128)
    predicted = L @ v6 * dt
    actual = grid.sample(to_gray(moved.rgb).astype(float)) - grid.sample(grey)
    assert np.corrcoef(predicted, actual)[0, 1] > 0.8


@pytest.mark.parametrize("motion", motion_pairs(4, 0.02, 0.0, seed=3))
def test_twist_points_toward_the_goal_on_small_translations(motion: np.ndarray) -> None:
    # photometric VS has a narrow basin: at 4 cm some cosines fell to 0.7 (8 cases, 128 px)
    cur = frame_at([0, 0, 0])
    goal = frame_at(motion[:3], motion[3:])
    out = CONTROLLERS.create("photometric", depth="true").step(ServoObservation(cur, goal.rgb))
    assert cosine(out.twist.as_vector(), motion) > 0.8


def test_current_interaction_and_blur_options_run() -> None:
    cur = frame_at([0, 0, 0])
    goal = frame_at([0.0, 0.0, 0.04])
    for kw in ({"interaction_at": "current"}, {"blur_sigma": 1.0}, {"depth": "rtvs"}):
        out = PhotometricVS(**kw).step(
            ServoObservation(cur, goal.rgb, previous=frame_at([0, 0, -0.03]))
        )
        assert out.twist.v_m_s[2] > 0, kw  # forward, toward the goal


def test_uniform_images_give_a_zero_twist_not_an_error() -> None:
    flat = np.full((128, 128, 3), 90, np.uint8)
    cur = frame_at([0, 0, 0])
    obs = ServoObservation(type(cur)(flat, 0.0, K128), flat)
    np.testing.assert_array_equal(PhotometricVS().step(obs).twist.as_vector(), 0.0)


def test_bad_options() -> None:
    with pytest.raises(ValueError, match="interaction_at"):
        PhotometricVS(interaction_at="both")
    with pytest.raises(ValueError, match="margin_px"):
        PhotometricVS(margin_px=1)
    with pytest.raises(ValueError, match="mu"):
        PhotometricVS(mu=-0.1)
