"""Cam-Axis baseline: constant speed along the optical axis, whatever the goal."""

from __future__ import annotations

import numpy as np
import pytest

from i2s_flight.servo.base import CONTROLLERS, ServoObservation
from i2s_flight.servo.cam_axis import CamAxis
from i2s_flight.servo.photometric import photometric_error
from tests.core._vision import frame_at


def test_moves_along_the_optical_axis_at_the_given_speed() -> None:
    cur = frame_at([0, 0, 0])
    for goal in (frame_at([0.05, 0, 0]), frame_at([0, 0, -0.05])):
        out = CONTROLLERS.create("cam-axis", speed_m_s=0.3).step(ServoObservation(cur, goal.rgb))
        np.testing.assert_array_equal(out.twist.as_vector(), [0, 0, 0.3, 0, 0, 0])
        assert out.twist.frame == "camera"
        assert out.photometric_error == pytest.approx(photometric_error(cur.rgb, goal.rgb))


def test_rejects_a_non_finite_speed() -> None:
    with pytest.raises(ValueError, match="speed_m_s"):
        CamAxis(speed_m_s=float("nan"))
