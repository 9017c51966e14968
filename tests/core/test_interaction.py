"""Interaction matrix against finite differences of projected 3D points; grid and conversions."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from i2s_flight.servo.interaction import (
    flow_normalised_to_px,
    flow_px_to_normalised,
    interaction_matrix,
    make_grid,
    normalise_pixels,
    predicted_flow_normalised,
    predicted_flow_px,
)
from i2s_flight.types import Intrinsics


def _project_after(P: np.ndarray, v6: np.ndarray, t: float) -> np.ndarray:
    """Normalised (x, y) of camera-frame points P (N, 3) after the camera moved by t * twist.

    The camera pose after t, in the initial camera frame: R = exp(t [w]), p = t v (same
    first-order motion as a constant twist); a point's coordinates become R^T (P - p).
    """
    R, _ = cv2.Rodrigues(t * v6[3:])
    Pc = (P - t * v6[:3]) @ R  # row-wise R^T (P - p)
    return Pc[:, :2] / Pc[:, 2:3]


@pytest.mark.parametrize("seed", range(5))
def test_matches_finite_differences_of_projected_points(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = 50
    Z = rng.uniform(0.5, 6.0, n)
    xy = rng.uniform(-0.7, 0.7, (n, 2))
    P = np.column_stack([xy * Z[:, None], Z])
    L = interaction_matrix(xy[:, 0], xy[:, 1], Z)
    assert L.shape == (2 * n, 6)
    for _ in range(4):
        v6 = rng.normal(size=6)
        h = 1e-6
        fd = (_project_after(P, v6, h) - _project_after(P, v6, -h)) / (2 * h)
        np.testing.assert_allclose(predicted_flow_normalised(L, v6), fd, atol=1e-6)


def test_rows_match_the_documented_formula() -> None:
    x, y, Z = 0.3, -0.2, 2.0
    L = interaction_matrix(np.array([x]), np.array([y]), np.array([Z]))
    np.testing.assert_allclose(L[0], [-1 / Z, 0, x / Z, x * y, -(1 + x * x), y])
    np.testing.assert_allclose(L[1], [0, -1 / Z, y / Z, 1 + y * y, -x * y, -x])


def test_grid_uses_the_real_K_without_swapping_width_and_height() -> None:
    K = Intrinsics(fx=100.0, fy=80.0, cx=70.0, cy=20.0, width=160, height=48)
    g = make_grid(K, stride=8)
    assert g.u_px.max() < 160 and g.v_px.max() < 48
    assert g.u_px.max() > 48  # columns run along the width
    assert g.n == len(range(4, 156, 8)) * len(range(4, 44, 8))
    np.testing.assert_allclose(g.x, (g.u_px - 70.0) / 100.0)
    np.testing.assert_allclose(g.y, (g.v_px - 20.0) / 80.0)
    img = np.arange(48 * 160).reshape(48, 160)
    np.testing.assert_array_equal(g.sample(img), g.v_px * 160 + g.u_px)
    with pytest.raises(ValueError, match="does not match"):
        g.sample(np.zeros((160, 48)))


def test_grid_rejects_bad_stride_and_margin() -> None:
    K = Intrinsics.from_fov(32, 32, 60)
    with pytest.raises(ValueError, match="stride"):
        make_grid(K, stride=0)
    with pytest.raises(ValueError, match="margin"):
        make_grid(K, stride=4, margin_px=16)


def test_pixel_conversions_round_trip_and_predicted_pixel_flow() -> None:
    K = Intrinsics(fx=120.0, fy=90.0, cx=40.0, cy=30.0, width=80, height=60)
    x, y = normalise_pixels(np.array([40.0, 160.0]), np.array([30.0, 120.0]), K)
    np.testing.assert_allclose([x, y], [[0.0, 1.0], [0.0, 1.0]])
    f = np.random.default_rng(0).normal(size=(7, 2))
    np.testing.assert_allclose(flow_normalised_to_px(flow_px_to_normalised(f, K), K), f)
    np.testing.assert_allclose(flow_px_to_normalised(f, K.K), flow_px_to_normalised(f, K))
    L = interaction_matrix(x, y, np.array([1.0, 2.0]))
    v = np.array([0.1, -0.2, 0.3, 0.01, 0.02, -0.03])
    np.testing.assert_allclose(predicted_flow_px(L, v, K), (L @ v).reshape(-1, 2) * [120.0, 90.0])
    np.testing.assert_allclose(predicted_flow_px(L, v, K.K), predicted_flow_px(L, v, K))
    with pytest.raises(ValueError, match="3x3"):
        flow_px_to_normalised(f, np.eye(2))


@pytest.mark.parametrize("bad", [0.0, -1.0, np.nan, np.inf])
def test_rejects_bad_depth(bad: float) -> None:
    with pytest.raises(ValueError, match="depth_m"):
        interaction_matrix(np.zeros(3), np.zeros(3), np.array([1.0, bad, 1.0]))


def test_rejects_mismatched_coordinates() -> None:
    with pytest.raises(ValueError, match="differ"):
        interaction_matrix(np.zeros(3), np.zeros(2), 1.0)
