"""Every controller solves in the multirotor's 4 DoF when given a DofSpec, and moves the
vehicle toward the goal: a goal view 10 cm ahead asks for forward body velocity."""

from __future__ import annotations

import numpy as np
import pytest

import i2s_flight.servo  # noqa: F401  (registers the controllers)
from i2s_flight.frames import R_FRD_CAM_LEVEL, make_transform
from i2s_flight.servo.base import CONTROLLERS, ServoObservation
from i2s_flight.servo.dof import DofSpec
from tests.core._vision import frame_at

# A level forward camera: optical axis = body forward.
T_BODY_CAM = make_transform(R_FRD_CAM_LEVEL, np.zeros(3))


@pytest.mark.parametrize("name", ["rtvs", "ibvs", "lm", "photometric", "cam-axis"])
def test_multirotor_dof_gives_a_body_twist_with_yaw_rate_only(name: str) -> None:
    ctl = CONTROLLERS.create(name, dof=DofSpec.multirotor4(T_BODY_CAM), seed=0)
    ctl.reset(0)
    current = frame_at((0.0, 0.0, 0.0))
    goal = frame_at((0.0, 0.0, 0.02 if name == "photometric" else 0.10))  # ahead along the axis
    out = ctl.step(
        ServoObservation(current=current, goal_rgb=goal.rgb, previous=frame_at((0.0, 0.0, -0.02)))
    )
    assert out.twist.frame == "body_frd"
    assert out.twist.w_rad_s[0] == 0.0 and out.twist.w_rad_s[1] == 0.0
    v = out.twist.v_m_s
    assert np.all(np.isfinite(v))
    # Toward the goal: forward dominates (body x is the optical axis here).
    assert v[0] > 0 and v[0] > 0.5 * np.linalg.norm(v), v
