"""Contract every vision-core controller passes: protocol, determinism, input checks."""

from __future__ import annotations

import numpy as np
import pytest

import i2s_flight.servo.cam_axis
import i2s_flight.servo.ibvs
import i2s_flight.servo.photometric  # noqa: F401  (register)
from i2s_flight.servo.base import CONTROLLERS, Controller, ServoObservation, ServoOutput
from i2s_flight.types import FlowField, Frame
from tests.core._vision import K128, frame_at

NAMES = ["ibvs", "lm", "photometric", "cam-axis"]


@pytest.fixture(scope="module")
def obs() -> ServoObservation:
    prev = frame_at([0.0, 0.0, -0.03])
    cur = frame_at([0.0, 0.0, 0.0])
    goal = frame_at([0.03, 0.0, 0.05])
    return ServoObservation(cur, goal.rgb, previous=prev)


@pytest.mark.parametrize("name", NAMES)
def test_protocol_and_output(name: str, obs: ServoObservation) -> None:
    ctrl = CONTROLLERS.create(name)
    assert isinstance(ctrl, Controller)
    ctrl.reset(seed=0)
    out = ctrl.step(obs)
    assert isinstance(out, ServoOutput)
    assert out.twist.frame == "camera"
    assert np.all(np.isfinite(out.twist.as_vector()))
    assert set(out.timings_s) == {"flow", "depth", "interaction", "optimisation", "total"}
    assert out.photometric_error > 0


@pytest.mark.parametrize("name", NAMES)
def test_deterministic_under_a_seed(name: str, obs: ServoObservation) -> None:
    a, b = CONTROLLERS.create(name), CONTROLLERS.create(name)
    a.reset(seed=7)
    b.reset(seed=7)
    va = [a.step(obs).twist.as_vector() for _ in range(2)]
    vb = [b.step(obs).twist.as_vector() for _ in range(2)]
    np.testing.assert_array_equal(va[0], vb[0])
    np.testing.assert_array_equal(va[1], vb[1])
    np.testing.assert_array_equal(va[0], va[1])


def _bad_observations() -> list[object]:
    cur = frame_at([0.0, 0.0, 0.0])
    small = Frame(np.zeros((64, 64, 3), np.uint8), 0.0, K128.scaled(64, 64))
    nan_flow = np.zeros((128, 128, 2), np.float32)
    nan_flow[10, 10, 0] = np.nan
    cases = [
        ("goal-grey", ServoObservation(cur, cur.rgb[..., 0]), "obs.goal_rgb: expected shape HxWx3"),
        ("goal-float", ServoObservation(cur, cur.rgb.astype(np.float32)), "uint8"),
        ("goal-empty", ServoObservation(cur, np.zeros((0, 0, 3), np.uint8)), "empty"),
        ("goal-size", ServoObservation(cur, small.rgb), "differs from the current image"),
        ("previous-size", ServoObservation(cur, cur.rgb, previous=small), "obs.previous"),
        (
            "flow-nan",
            ServoObservation(cur, cur.rgb, flow_to_goal=FlowField(nan_flow)),
            "non-finite",
        ),
        (
            "flow-size",
            ServoObservation(
                cur, cur.rgb, flow_to_goal=FlowField(np.zeros((64, 64, 2), np.float32))
            ),
            "obs.flow_to_goal",
        ),
        ("not-an-observation", cur, "ServoObservation"),
    ]
    return [pytest.param(bad, match, id=case) for case, bad, match in cases]


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize(("bad", "match"), _bad_observations())
def test_rejects_bad_input(name: str, bad: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        CONTROLLERS.create(name).step(bad)  # type: ignore[arg-type]


def test_frames_reject_empty_images() -> None:
    with pytest.raises(ValueError, match="empty"):
        Frame(np.zeros((0, 0, 3), np.uint8), 0.0, K128)
