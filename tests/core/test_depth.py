"""Depth proxies: formulas, guards (zero flow, NaN, first frame), the sim's depth, the grid helper."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from i2s_flight.flow import make_flow
from i2s_flight.servo.depth import DEPTH_PROXIES, DepthProxy, depth_at_grid, make_depth
from i2s_flight.servo.interaction import make_grid
from tests.core._vision import K128, frame_at

FLOW_PROXIES = ["dfvs", "rtvs", "pybullet"]


def test_all_registered_and_protocol() -> None:
    assert set(DEPTH_PROXIES.names()) == {"constant", "dfvs", "motion", "pybullet", "rtvs", "true"}
    for name in DEPTH_PROXIES.names():
        assert isinstance(make_depth(name), DepthProxy)


def test_formulas() -> None:
    m = np.array([0.5, 1.0, 2.0, 4.0])
    np.testing.assert_allclose(make_depth("dfvs")(4, m), 1.0 / m)
    np.testing.assert_allclose(make_depth("rtvs")(4, m), 0.6 * (1 / (1 + np.exp(-1 / m)) - 0.5))
    np.testing.assert_allclose(make_depth("pybullet")(4, m), 0.1 / ((1 + np.exp(-1 / m)) - 0.5))
    # more flow (nearer) -> smaller depth, for every proxy
    for name in FLOW_PROXIES:
        assert np.all(np.diff(make_depth(name)(4, m)) < 0)


@pytest.mark.parametrize("name", FLOW_PROXIES)
def test_first_frame_and_zero_flow_fall_back(name: str) -> None:
    truth = np.array([1.0, 2.0, 3.0])
    constant = make_depth(name, use_true_first=False, fallback_m=0.7)
    np.testing.assert_allclose(constant(3, None, truth), 0.7)
    np.testing.assert_allclose(constant(3, np.zeros(3), truth), 0.7)  # hovering: no parallax
    with_truth = DEPTH_PROXIES.create(name, use_true_first=True, fallback_m=0.9)
    np.testing.assert_allclose(with_truth(3, None, truth), truth)
    np.testing.assert_allclose(with_truth(3, np.zeros(3), None), 0.9)


def test_dfvs_takes_the_true_depth_first_by_default() -> None:
    np.testing.assert_allclose(make_depth("dfvs")(2, None, np.array([1.5, 2.5])), [1.5, 2.5])


@pytest.mark.parametrize("name", FLOW_PROXIES)
def test_zero_and_nan_entries_are_guarded(name: str) -> None:
    z = make_depth(name)(5, np.array([0.0, np.nan, 1.0, 2.0, np.inf]))
    assert np.all(np.isfinite(z)) and np.all(z > 0)
    # a zero-flow pixel is clipped at min_flow_px, not divided by zero
    assert z[0] == pytest.approx(make_depth(name)(1, np.array([0.05]))[0])


@settings(max_examples=60, deadline=None)
@given(
    name=st.sampled_from(FLOW_PROXIES),
    m=arrays(
        np.float64, st.integers(1, 40), elements=st.floats(allow_nan=True, allow_infinity=True)
    ),
)
def test_flow_proxies_always_finite_positive(name: str, m: np.ndarray) -> None:
    z = make_depth(name)(m.size, np.abs(m))
    assert z.shape == m.shape
    assert np.all(np.isfinite(z)) and np.all(z > 0)


def test_true_and_constant() -> None:
    np.testing.assert_allclose(make_depth("constant", value_m=2.5)(3), 2.5)
    np.testing.assert_allclose(make_depth("true")(3, None, np.array([1.0, np.inf, 3.0])), [1, 2, 3])
    with pytest.raises(ValueError, match="Frame.depth_m"):
        make_depth("true")(3)
    with pytest.raises(ValueError, match="no finite positive"):
        make_depth("true")(2, None, np.array([0.0, np.nan]))
    with pytest.raises(ValueError, match="value_m"):
        make_depth("constant", value_m=0.0)


def test_shapes_are_checked() -> None:
    with pytest.raises(ValueError, match=r"m_px: expected shape \(3,\)"):
        make_depth("rtvs")(3, np.ones(4))
    with pytest.raises(ValueError, match=r"n: expected >= 1"):
        make_depth("constant")(0)
    with pytest.raises(ValueError, match="fallback_m"):
        make_depth("dfvs", fallback_m=-1.0)


def test_depth_at_grid_uses_flow_to_the_previous_frame() -> None:
    grid = make_grid(K128, stride=8)
    prev = frame_at([0.0, 0.0, -0.05])
    cur = frame_at([0.0, 0.0, 0.0])
    flow = make_flow("dis")
    z_true = depth_at_grid(make_depth("true"), grid, cur, prev, None)
    assert cur.depth_m is not None
    np.testing.assert_allclose(z_true, grid.sample(cur.depth_m))
    # first frame: no previous -> the DFVS proxy takes the sim's depth
    np.testing.assert_allclose(depth_at_grid(make_depth("dfvs"), grid, cur, None, flow), z_true)
    z = depth_at_grid(make_depth("dfvs", use_true_first=False), grid, cur, prev, flow)
    assert z.shape == (grid.n,) and np.all(np.isfinite(z)) and np.all(z > 0)
    assert np.std(z) > 0  # the flow carried depth information
    with pytest.raises(ValueError, match="needs a flow estimator"):
        depth_at_grid(make_depth("rtvs"), grid, cur, prev, None)
