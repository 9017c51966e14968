"""Flow-based IBVS: Gauss-Newton (``ibvs``) and Levenberg-Marquardt (``lm``), camera frame.

Both use :class:`~i2s_flight.servo.pipeline.ServoPipeline` (target flow ``f* = F(I_t, I_g)``,
depth, interaction matrix L) and the error ``e = s - s* = -f*`` (normalised):

- Gauss-Newton: ``v = -gain * pinv(L) e``
- Levenberg-Marquardt (DFVS, ViSP): ``v = -gain * (H + mu * diag(H))^-1 L^T e``, ``H = L^T L``,
  with a diagonal damping matrix (not DFVS' numpy code, which added ``mu * diag(H)`` as a row
  to every row of H).

``gain`` is in 1/s: with true depth, ``gain = 1`` asks for the goal displacement in one second.
"""

from __future__ import annotations

import time

import numpy as np

from i2s_flight.flow.base import FlowEstimator
from i2s_flight.servo.base import CONTROLLERS, ServoObservation, ServoOutput
from i2s_flight.servo.depth import DepthProxy
from i2s_flight.servo.dof import DofSpec
from i2s_flight.servo.pipeline import (
    ServoPipeline,
    cap_translation,
    finish_output,
    pinv_solve,
    solve_damped,
)


class FlowIBVS:
    """IBVS on dense-flow point features; ``mu = None`` is Gauss-Newton, a float is LM."""

    def __init__(
        self,
        gain: float = 0.5,
        mu: float | None = None,
        flow: str | FlowEstimator = "dis",
        depth: str | DepthProxy = "dfvs",
        stride: int = 8,
        flow_kw: dict[str, object] | None = None,
        depth_kw: dict[str, object] | None = None,
        max_speed_m_s: float | None = None,
        pipeline: ServoPipeline | None = None,
        dof: DofSpec | str = "camera6",
        seed: int | None = None,
    ) -> None:
        if not (np.isfinite(gain) and gain > 0):
            raise ValueError(f"{type(self).__name__}.gain: expected finite and > 0, got {gain}")
        if mu is not None and not (np.isfinite(mu) and mu >= 0):
            raise ValueError(f"{type(self).__name__}.mu: expected finite and >= 0, got {mu}")
        if max_speed_m_s is not None and not max_speed_m_s > 0:
            raise ValueError(
                f"{type(self).__name__}.max_speed_m_s: expected > 0, got {max_speed_m_s}"
            )
        self.gain, self.mu, self.max_speed_m_s = float(gain), mu, max_speed_m_s
        self.pipeline = pipeline or ServoPipeline(
            flow=flow, depth=depth, stride=stride, flow_kw=flow_kw, depth_kw=depth_kw
        )
        self.name = "ibvs" if mu is None else "lm"
        self.dof = dof if isinstance(dof, DofSpec) else DofSpec(dof)  # type: ignore[arg-type]
        self.seed: int | None = seed

    def reset(self, seed: int | None = None) -> None:
        self.seed = seed  # deterministic: nothing random

    def solve(self, L: np.ndarray, e: np.ndarray) -> np.ndarray:
        """The commandable-DoF velocity for ``L`` (2N x n: already times the DoF Jacobian)
        and error ``e`` (2N,)."""
        H, g = L.T @ L, L.T @ e
        if self.mu is None:
            return -self.gain * pinv_solve(H, g)  # = -gain pinv(L) e
        return -self.gain * solve_damped(H, g, self.mu)

    def step(self, obs: ServoObservation, *, R_level_body: np.ndarray | None = None) -> ServoOutput:
        """One step; for a multirotor the law is solved in its 4 DoF through ``L @ J``."""
        terms = self.pipeline.run(obs)
        t = time.perf_counter()
        A = terms.L if self.dof.kind == "camera6" else terms.L @ self.dof.jacobian(R_level_body)
        q = cap_translation(self.solve(A, terms.error), self.max_speed_m_s)
        timings = {**terms.timings_s, "optimisation": time.perf_counter() - t}
        info = {
            "flow_rms_px": float(np.sqrt(np.mean(np.sum(terms.f_star_px**2, axis=1)))),
            "n_features": float(terms.grid.n),
        }
        return finish_output(
            self.dof.to_twist(q), terms.photometric_error, timings, terms.t_start_s, info
        )


@CONTROLLERS.register("ibvs")
def make_ibvs(**kwargs: object) -> FlowIBVS:
    """Gauss-Newton IBVS (``v = -gain pinv(L) e``); keyword arguments as :class:`FlowIBVS`."""
    if "mu" in kwargs:
        raise ValueError("controller 'ibvs' is Gauss-Newton and takes no 'mu'; use 'lm'")
    return FlowIBVS(**kwargs)  # type: ignore[arg-type]


@CONTROLLERS.register("lm")
def make_lm(mu: float = 0.01, **kwargs: object) -> FlowIBVS:
    """Levenberg-Marquardt IBVS; ``mu`` 0.01 as ViSP (DFVS used 0.03-0.1 at its depth scale).

    Larger ``mu`` damps the weakly observed directions (translation x vs rotation y) and bends
    the twist away from the goal direction: on the synthetic room, mu 0.05 gave cosines as low
    as 0.3 where 0.01 kept them above 0.9.
    """
    return FlowIBVS(mu=mu, **kwargs)  # type: ignore[arg-type]
