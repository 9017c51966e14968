"""Cam-Axis baseline (paper): fly at constant speed along the camera's optical axis."""

from __future__ import annotations

import time

import numpy as np

from i2s_flight.servo.base import CONTROLLERS, ServoObservation, ServoOutput
from i2s_flight.servo.common import check_observation, finish_output
from i2s_flight.servo.dof import DofSpec
from i2s_flight.servo.photometric import photometric_error


class CamAxis:
    """Twist ``(0, 0, speed_m_s, 0, 0, 0)`` in the camera frame, whatever the goal says.

    The goal image is used only for the photometric error (so convergence can be judged).
    """

    name = "cam-axis"

    def __init__(
        self, speed_m_s: float = 0.2, dof: DofSpec | str = "camera6", seed: int | None = None
    ) -> None:
        if not np.isfinite(speed_m_s):
            raise ValueError(f"CamAxis.speed_m_s: expected a finite speed, got {speed_m_s}")
        self.speed_m_s = float(speed_m_s)
        self.dof = dof if isinstance(dof, DofSpec) else DofSpec(dof)  # type: ignore[arg-type]
        self.seed: int | None = seed

    def reset(self, seed: int | None = None) -> None:
        self.seed = seed

    def step(self, obs: ServoObservation) -> ServoOutput:
        t0 = time.perf_counter()
        check_observation(obs)
        v_cam = np.array([0.0, 0.0, self.speed_m_s, 0.0, 0.0, 0.0])
        # A multirotor flies the optical axis as well as its 4 DoF allow (least squares).
        twist = self.dof.to_twist(self.dof.project_camera_twist(v_cam))
        return finish_output(twist, photometric_error(obs.current.rgb, obs.goal_rgb), {}, t0)


CONTROLLERS.register("cam-axis")(CamAxis)
