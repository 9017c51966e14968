"""The flow -> depth -> interaction-matrix pipeline shared by the flow-based controllers.

A controller builds one :class:`ServoPipeline` and calls :meth:`ServoPipeline.run` per step;
it gets back :class:`FlowServoTerms` (target flow, error, depth, L, per-stage timings) and only
has to solve for the twist, then wrap it with :func:`finish_output`::

    terms = pipeline.run(obs)                      # 1-3: flow, depth, L (timed)
    t = time.perf_counter()
    v6 = -gain * pinv_solve(terms.L.T @ terms.L, terms.L.T @ terms.error)  # 4: optimisation
    timings = {**terms.timings_s, "optimisation": time.perf_counter() - t}
    return finish_output(Twist.from_vector(v6), terms.photometric_error, timings, terms.t_start_s)

A controller that must act between stages (RTVS de-rotates the depth flow) uses the pieces:
:meth:`ServoPipeline.grid_for`, :meth:`ServoPipeline.target_flow`, ``pipeline.depth`` /
``pipeline.depth_flow`` with :func:`~i2s_flight.servo.depth.depth_at_grid`, and
:func:`~i2s_flight.servo.interaction.interaction_matrix`.

Sign convention: the target flow ``f* = F(I_t, I_g)`` says where each current pixel is in the
goal image. A camera twist ``v`` moves features by ``L v`` (normalised units per second), so
the twist that brings the view to the goal solves ``L v ~ f*``; the classical IBVS error is
``e = s - s* = -f*`` (``terms.error``) and ``v = -lambda pinv(L) e``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from i2s_flight.flow.base import FLOW_ESTIMATORS, FlowEstimator
from i2s_flight.flow.checks import check_flow
from i2s_flight.servo.base import ServoObservation
from i2s_flight.servo.common import (
    TIMING_KEYS,
    cap_translation,
    check_observation,
    finish_output,
    pinv_solve,
    solve_damped,
)
from i2s_flight.servo.depth import DEPTH_PROXIES, DepthProxy, depth_at_grid
from i2s_flight.servo.interaction import (
    SampleGrid,
    flow_px_to_normalised,
    interaction_matrix,
    make_grid,
)
from i2s_flight.servo.photometric import photometric_error
from i2s_flight.types import FlowField, Intrinsics

__all__ = [
    "TIMING_KEYS",
    "FlowServoTerms",
    "ServoPipeline",
    "cap_translation",
    "check_observation",
    "finish_output",
    "pinv_solve",
    "solve_damped",
]


@dataclass(frozen=True)
class FlowServoTerms:
    """Everything a flow-based controller needs at one step (N grid points).

    - ``grid``: the sampled pixels and their normalised coordinates.
    - ``flow_to_goal``: dense ``F(I_t, I_g)`` in pixels.
    - ``f_star_px`` / ``f_star``: the target flow at the grid, (N, 2), pixels / normalised.
    - ``error``: ``e = s - s* = -f_star.reshape(-1)``, (2N,), normalised, interleaved like L.
    - ``depth``: (N,) depth (or proxy) at the grid; ``L``: (2N, 6) interaction matrix.
    - ``photometric_error``: PE(current, goal); ``timings_s``: "flow", "depth", "interaction";
      ``t_start_s``: ``time.perf_counter()`` when the step began (for the "total").
    """

    grid: SampleGrid
    flow_to_goal: FlowField
    f_star_px: np.ndarray
    f_star: np.ndarray
    error: np.ndarray
    depth: np.ndarray
    L: np.ndarray
    photometric_error: float
    t_start_s: float
    timings_s: dict[str, float] = field(default_factory=dict)


class ServoPipeline:
    """Target flow, depth and interaction matrix on a strided grid, each stage timed.

    ``flow``: a flow estimator or a registered name ("dis", with ``flow_kw`` e.g.
    ``{"preset": "fast"}``); ``depth``: a depth proxy or name ("rtvs", "dfvs", "pybullet",
    "true", "constant", with ``depth_kw``); ``depth_flow``: the estimator for the depth flow
    ``F(I_t, I_{t-1})`` (default: the same as ``flow``); ``stride`` / ``margin_px``: the grid.
    If ``obs.flow_to_goal`` is given it is used instead of computing the target flow.
    """

    def __init__(
        self,
        flow: str | FlowEstimator = "dis",
        depth: str | DepthProxy = "rtvs",
        stride: int = 8,
        margin_px: int | None = None,
        flow_kw: dict[str, object] | None = None,
        depth_kw: dict[str, object] | None = None,
        depth_flow: str | FlowEstimator | None = None,
    ) -> None:
        if stride < 1:
            raise ValueError(f"ServoPipeline.stride: expected >= 1, got {stride}")
        self.flow: FlowEstimator = (
            FLOW_ESTIMATORS.create(flow, **(flow_kw or {})) if isinstance(flow, str) else flow
        )
        self.depth: DepthProxy = (
            DEPTH_PROXIES.create(depth, **(depth_kw or {})) if isinstance(depth, str) else depth
        )
        if depth_flow is None:
            self.depth_flow: FlowEstimator = self.flow
        else:
            self.depth_flow = (
                FLOW_ESTIMATORS.create(depth_flow) if isinstance(depth_flow, str) else depth_flow
            )
        self.stride = stride
        self.margin_px = margin_px
        self._grids: dict[Intrinsics, SampleGrid] = {}

    def grid_for(self, intrinsics: Intrinsics) -> SampleGrid:
        """The (cached) sampling grid for these intrinsics."""
        grid = self._grids.get(intrinsics)
        if grid is None:
            grid = self._grids[intrinsics] = make_grid(intrinsics, self.stride, self.margin_px)
        return grid

    def target_flow(self, obs: ServoObservation) -> FlowField:
        """``F(I_t, I_g)``: ``obs.flow_to_goal`` if given, else computed; checked finite."""
        h, w = obs.current.rgb.shape[:2]
        if obs.flow_to_goal is not None:
            return check_flow("obs.flow_to_goal", obs.flow_to_goal, h, w)
        return check_flow("flow current->goal", self.flow(obs.current.rgb, obs.goal_rgb), h, w)

    def run(self, obs: ServoObservation) -> FlowServoTerms:
        """1. check, 2. target flow, 3. depth, 4. interaction matrix (timed per stage)."""
        t_start = time.perf_counter()
        check_observation(obs)
        K = obs.current.intrinsics
        grid = self.grid_for(K)

        t = time.perf_counter()
        flow = self.target_flow(obs)
        f_star_px = grid.sample(flow.uv_px).astype(np.float64)
        t_flow = time.perf_counter() - t

        t = time.perf_counter()
        z = depth_at_grid(self.depth, grid, obs.current, obs.previous, self.depth_flow)
        t_depth = time.perf_counter() - t

        t = time.perf_counter()
        L = interaction_matrix(grid.x, grid.y, z)
        f_star = flow_px_to_normalised(f_star_px, K)
        error = -f_star.reshape(-1)
        t_inter = time.perf_counter() - t

        return FlowServoTerms(
            grid=grid,
            flow_to_goal=flow,
            f_star_px=f_star_px,
            f_star=f_star,
            error=error,
            depth=z,
            L=L,
            photometric_error=photometric_error(obs.current.rgb, obs.goal_rgb),
            t_start_s=t_start,
            timings_s={"flow": t_flow, "depth": t_depth, "interaction": t_inter},
        )
