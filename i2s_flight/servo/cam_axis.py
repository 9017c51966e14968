"""Cam-Axis baseline (paper): fly at constant speed along the camera's optical axis."""

from __future__ import annotations

import time

import numpy as np

from i2s_flight.servo.base import CONTROLLERS, ServoObservation, ServoOutput
from i2s_flight.servo.common import check_observation, finish_output
from i2s_flight.servo.photometric import photometric_error
from i2s_flight.types import Twist


class CamAxis:
    """Twist ``(0, 0, speed_m_s, 0, 0, 0)`` in the camera frame, whatever the goal says.

    The goal image is used only for the photometric error (so convergence can be judged).
    """

    name = "cam-axis"

    def __init__(self, speed_m_s: float = 0.2) -> None:
        if not np.isfinite(speed_m_s):
            raise ValueError(f"CamAxis.speed_m_s: expected a finite speed, got {speed_m_s}")
        self.speed_m_s = float(speed_m_s)
        self.seed: int | None = None

    def reset(self, seed: int | None = None) -> None:
        self.seed = seed

    def step(self, obs: ServoObservation) -> ServoOutput:
        t0 = time.perf_counter()
        check_observation(obs)
        twist = Twist(np.array([0.0, 0.0, self.speed_m_s]), np.zeros(3), "camera")
        return finish_output(twist, photometric_error(obs.current.rgb, obs.goal_rgb), {}, t0)


CONTROLLERS.register("cam-axis")(CamAxis)
