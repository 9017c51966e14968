"""The autopilot's own estimate of where it is: the truth plus an EKF-like error (issue 16).

A real PX4 (SIH) reported a position up to 1.2 m from the truth and drifted 0.3-1.4 m in a
3 s hold; a perfect shim hid both, and the app's arrival checks (0.15 m) assumed a perfect
hover. The strict shim therefore reports, and controls on, an estimate:

- **Horizontal drift.** The position error ``e`` wanders as a GPS fix's bias does: its
  rate ``r`` is a slowly varying Ornstein-Uhlenbeck process (``drift_sigma_m_s`` over
  ``drift_tau_s``), ``e`` integrates it and is pulled back to the truth over ``pull_tau_s``,
  bounded at ``max_xy_m``: a smooth, bounded random walk with mean reversion. The velocity
  estimate stays the truth's (GPS Doppler and the IMU keep it), so the reported position
  moves without its velocity showing it, as EKF corrections do. An autopilot holding
  position on its estimate lets the true vehicle wander by the error's change; a velocity
  command flies true; a loop closed by the app on the reported position sees the wander.
- **Altitude noise.** GPS/baro-like, correlated: an OU process of ``alt_sigma_m`` over
  ``alt_tau_s`` on the reported altitude only (the vertical velocity estimate stays clean).

The vehicle's controller tracks the estimate: :meth:`EstimatorError.to_truth` moves a
setpoint given in the estimate's frame into the truth's. Everything is drawn from the sim's
seed, one step per physics tick, so a lockstep flight stays reproducible per seed; the judge,
the camera and the oracle keep the truth. Magnitudes: :data:`sitl.realism.ESTIMATOR_DEFAULTS`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.vehicle_state import ControlTarget, VehicleState

_BLOCK = 1024  # normals drawn at a time: one numpy call per ~4 s of sim time


@dataclass(frozen=True)
class EstimatorNoise:
    """The estimate's error model; all zero (:meth:`none`) reports the truth."""

    drift_sigma_m_s: float = 0.0  # stationary std of the error's rate, per horizontal axis
    drift_tau_s: float = 5.0  # its correlation time
    pull_tau_s: float = 3.0  # the position error's pull back to the truth (GPS fusion)
    max_xy_m: float = 1.0  # bound of the horizontal position error
    alt_sigma_m: float = 0.0  # stationary std of the altitude noise
    alt_tau_s: float = 1.0  # its correlation time

    def __post_init__(self) -> None:
        for name in ("drift_sigma_m_s", "alt_sigma_m", "max_xy_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"EstimatorNoise.{name}: must be finite and >= 0, got {v}")
        for name in ("drift_tau_s", "pull_tau_s", "alt_tau_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"EstimatorNoise.{name}: must be finite and > 0, got {v}")

    @classmethod
    def none(cls) -> EstimatorNoise:
        return cls()

    @property
    def enabled(self) -> bool:
        return self.drift_sigma_m_s > 0.0 or self.alt_sigma_m > 0.0


class EstimatorError:
    """The estimate's error, one :meth:`step` per physics tick of ``dt_s``."""

    def __init__(self, noise: EstimatorNoise, seed: int, dt_s: float) -> None:
        self.noise = noise
        self.enabled = noise.enabled
        self._rng = np.random.default_rng([seed, 0xE4F])
        self._dt = dt_s
        # Exact OU discretisation: x <- a x + sigma sqrt(1 - a^2) n.
        self._a_b = math.exp(-dt_s / noise.drift_tau_s)
        self._k_b = noise.drift_sigma_m_s * math.sqrt(1.0 - self._a_b * self._a_b)
        self._a_z = math.exp(-dt_s / noise.alt_tau_s)
        self._k_z = noise.alt_sigma_m * math.sqrt(1.0 - self._a_z * self._a_z)
        self._pull = dt_s / noise.pull_tau_s
        self._normals: list[list[float]] = []
        self._i = _BLOCK
        self.rate_m_s = [0.0, 0.0]  # the horizontal error's rate (N, E)
        self.e_m = [0.0, 0.0, 0.0]  # position error (N, E, D)

    def _next(self) -> list[float]:
        if self._i >= _BLOCK:
            self._normals = self._rng.standard_normal((_BLOCK, 3)).tolist()
            self._i = 0
        n = self._normals[self._i]
        self._i += 1
        return n

    def step(self) -> None:
        if not self.enabled:
            return
        n0, n1, n2 = self._next()
        b, e = self.rate_m_s, self.e_m
        b[0] = self._a_b * b[0] + self._k_b * n0
        b[1] = self._a_b * b[1] + self._k_b * n1
        e0 = e[0] + (b[0] - e[0] / self.noise.pull_tau_s) * self._dt
        e1 = e[1] + (b[1] - e[1] / self.noise.pull_tau_s) * self._dt
        r = math.hypot(e0, e1)
        if r > self.noise.max_xy_m:
            e0, e1 = e0 * self.noise.max_xy_m / r, e1 * self.noise.max_xy_m / r
        e[0], e[1] = e0, e1
        e[2] = self._a_z * e[2] + self._k_z * n2

    def estimate(self, truth: VehicleState) -> VehicleState:
        """What the autopilot believes: the truth itself when the model is off."""
        if not self.enabled:
            return truth
        est = VehicleState.__new__(VehicleState)  # the truth's arrays are valid already
        est.t_s = truth.t_s
        est.p_ned_m = truth.p_ned_m + np.array(self.e_m)
        est.v_ned_m_s = truth.v_ned_m_s
        est.a_ned_m_s2 = truth.a_ned_m_s2
        est.q_ned_frd = truth.q_ned_frd
        est.w_frd_rad_s = truth.w_frd_rad_s
        est.on_ground = truth.on_ground  # the land detector works on thrust and motion
        est.crashed = truth.crashed
        return est

    def to_truth(self, target: ControlTarget) -> ControlTarget:
        """A setpoint meant for the estimate, as the truth's controller must track it.

        The position loop is linear in (p_sp - p): tracking ``p_sp`` with the estimate
        ``p + e`` is tracking ``p_sp - e`` with the truth; velocities are the truth's
        already. NaN (uncontrolled) stays NaN.
        """
        if not self.enabled or target.mode != "setpoint":
            return target
        out = ControlTarget.__new__(ControlTarget)  # validated already; only shifted
        out.__dict__.update(target.__dict__)
        out.p_ned_m = target.p_ned_m - np.array(self.e_m)
        return out
