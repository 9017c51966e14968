"""RTVS: the paper's IBVS controller (Katara, Harish et al., "RTVS", IROS'21), in numpy.

One control step (see docs/method.md, "RTVS controller"):

1. Target flow ``f* = F(I_t, I_g)`` (current -> goal, pixels) on a strided grid; DIS-MEDIUM
   pre-aligned by the global shift from phase correlation (:mod:`prealign`), so starts with
   25-37 px of motion do not lose the flow.
2. Depth at the grid: a flow proxy from ``F(I_t, I_{t-1})`` (default "dfvs", ``Z = 1/m``),
   or the sim's; optionally de-rotated by the attitude change (``R_prev_cur``).
3. Interaction matrix ``L`` from the real K (pixels), times ``J`` of the :class:`DofSpec`, and
   the network's unit range (``action_range`` times ``dt_s``): ``A = L_px J S`` maps the
   network output ``a`` to image motion per control step. The kinematic model holds ``a``
   constant over the horizon: predicted flow ``H A a``. Its squared error over all pixels is
   a quadratic in ``a``: ``H^2 a^T G a - 2 H a^T b + c`` with ``G = A^T A (+ mu diag)``,
   ``b = A^T f*``, ``c = f*^T f*`` -- a sample's loss costs O(n^2), not O(pixels).
4. The directional network (:mod:`directional_net`) turns 16 draws of N(0.5, 0.5) into
   candidate actions ``a = 2 sigmoid - 1``; ``iterations`` Adam steps (lr 0.005,
   betas (0.93, 0.999)) on the summed loss of all samples; then a fresh batch is drawn and the
   sample of lowest loss is the action. Network and Adam state persist across steps (online
   learning, as upstream) until :meth:`RTVS.reset`.
5. Twist ``q = action_range * a`` (m/s, rad/s) in the DoF of the spec; translational speed
   capped at ``max_speed_m_s`` by scaling the whole twist (its flow direction is kept).

Departures from the upstream code, on purpose (method.md lists the quirks):
- no softmax over a scalar (it multiplies by 1); no final ``v / ||v||`` (the step shrinks as
  the error does, instead of a constant speed that circles the goal);
- the real K (upstream normalised by half the image size with H and W swapped);
- optional elite (top-k) refit of the sampling distribution; OFF by default, as upstream, which
  builds it once and never updates it;
- the selection pass runs the network without dropout (upstream never calls ``eval()``);
- the network's unit is ``action_range`` (0.5 m/s, 0.5 rad/s), not 1 m (1 rad) per step, so
  its first, untrained outputs stay within the speed cap;
- the loss is divided by ``c`` (the loss of not moving): Adam's second moment (beta2 0.999,
  ~1000 steps of memory) otherwise keeps the scale of the first, large flows and the network
  stops following the optimum near the goal (11/20 -> 16/20 converged in the door world);
- Levenberg-Marquardt's diagonal damping ``mu = 0.01`` in ``G`` (0 = upstream): with a flow
  depth proxy translation is weakly observed and the undamped fit drifts along it;
- upstream's default depth formula is ``depth="rtvs"``: it squeezes depth into (0, 0.3] and
  saturates on sub-pixel flows; in the door world it failed 5 of 8 multirotor runs, "dfvs" 1;
- a seeded numpy Generator for initialisation, noise and dropout: same seed, same output;
- on a multirotor (docs/servo.md): the tilt is taken out of the target flow (``R_cur_goal``),
  the depth flow (``R_prev_cur``) and the error (``level_error``); metric depth from the
  camera motion (``depth="motion"``); the vehicle's velocity lag in the horizon.
"""

from __future__ import annotations

import time

import numpy as np

from i2s_flight.flow.base import FLOW_ESTIMATORS, FlowEstimator
from i2s_flight.flow.checks import check_flow
from i2s_flight.frames import derotate_flow_at
from i2s_flight.servo.attitude import check_rotation, levelled
from i2s_flight.servo.base import CONTROLLERS, ServoObservation, ServoOutput
from i2s_flight.servo.common import cap_translation, check_observation, finish_output
from i2s_flight.servo.depth import DepthProxy, MotionDepth, depth_at_grid
from i2s_flight.servo.directional_net import (
    NOISE_DIM,
    Adam,
    DirectionalNet,
    QuadraticLoss,
    exact_minimiser,
)
from i2s_flight.servo.directional_net import blas_threads as limit_blas_threads
from i2s_flight.servo.dof import DofSpec
from i2s_flight.servo.horizon import carry_on, move_suppression
from i2s_flight.servo.interaction import SampleGrid, interaction_matrix
from i2s_flight.servo.photometric import fast_photometric_error
from i2s_flight.servo.pipeline import ServoPipeline
from i2s_flight.servo.prealign import PhaseAlignedFlow
from i2s_flight.servo.rtvs_options import check_rtvs_options

# Upstream (RTVS-Integrated-PyBullet) values.
RTVS_LR = 0.005
RTVS_BETAS = (0.93, 0.999)
RTVS_N_SAMPLES = 16
RTVS_INIT_MU = 0.5
RTVS_INIT_SIGMA = 0.5
RTVS_DROPOUT = 0.6
RTVS_ADAPTIVE_PE = 3000.0
RTVS_ADAPTIVE_HORIZON = 6.0


class RTVS:
    """RTVS controller; ``step`` returns a twist in the frame of ``dof`` ("camera" for
    ``camera6``, "body_frd" with ``w = (0, 0, yaw_rate)`` for ``multirotor4``).

    Parameters (upstream value in brackets):
    ``horizon`` H in control steps of ``dt_s`` [10]; ``adaptive_horizon``: H = 6 once PE < 3000
    [on; upstream also shrinks H for 3600 < PE < 6000]; ``iterations`` Adam steps per control
    step [1; 5 here: 3 converged 19/20, 5 20/20]; ``n_samples`` [16]; ``lr``, ``betas``
    [0.005, (0.93, 0.999)]; ``dropout`` [0.6]; ``dropout_at_selection`` [upstream: on];
    ``elite`` k > 0 refits N(mu, sigma) of the network input to the k best samples after each
    step, sigma floored at ``elite_min_sigma`` [0: off]; ``action_range`` (m/s, rad/s) of a
    network output of 1 [None: 1 m and 1 rad per step]; ``damping`` [0]; ``normalise_loss``
    [off]; ``max_speed_m_s`` [0.5]; ``max_rate_rad_s`` optional cap on the angular rate;
    ``dt_s`` the time unit of the horizon (the control period the model assumes); ``stride``
    of the sample grid (8: 32 x 32 points at 256 px); ``depth`` a depth proxy name ("dfvs",
    "rtvs", "pybullet", "true", "constant") with ``depth_kw``; ``depth_median_m`` rescales the
    proxy to this median (the proxies are relative); ``flow`` a flow estimator name or instance
    (DIS medium) with ``flow_kw``; ``prealign`` the phase-correlation aid for the target flow;
    ``dof`` a :class:`DofSpec` or "camera6" / "multirotor4"; ``seed`` of the numpy Generator;
    ``blas_threads`` numpy's OpenBLAS threads during the network step (1; None: as is);
    ``vehicle_tau_s`` the carrier's velocity time constant for the horizon model
    (:mod:`horizon`; None: the camera takes the command at once, as upstream);
    ``level_error``: with ``R_cur_goal`` the photometric error is taken on the current image
    re-projected to the goal's tilt (:mod:`attitude`); ``depth_baseline_steps``: how many
    frames back the caller takes ``obs.previous`` from for the depth (a hint to the skill);
    ``selection``: the action is the best of a fresh batch of draws ("best", upstream) or the
    network at the mean of its input distribution ("mean": no draw, so no chatter between
    successive draws) or the exact minimiser the network approximates ("lsq", a departure:
    :func:`exact_minimiser`; docs/servo.md measures it); ``delta_weight`` w > 0 adds MPC's
    move suppression ``w |q - q_prev|^2`` (per (m/s)^2, (rad/s)^2 of change from the last
    command, against 1 for not moving) to the loss [0: off, as upstream].

    Extra, optional inputs of :meth:`step` (from the autopilot attitude; keyword-only, so the
    ``Controller`` protocol still holds): ``R_prev_cur`` de-rotates the depth flow by the
    camera rotation between the previous and the current frame; ``R_cur_goal`` de-rotates the
    target flow by a rotation of the goal camera relative to the current one that the DoF
    cannot command (a multirotor's tilt); ``R_level_body`` is the current roll/pitch for the
    4-DoF Jacobian; ``c_prev_in_cur_m`` the previous frame's camera centre in the current
    camera frame (for ``depth="motion"``); ``q_now`` the carrier's current velocity in the DoF
    (for ``vehicle_tau_s``).
    """

    name = "rtvs"

    def __init__(
        self,
        horizon: float = 10.0,
        adaptive_horizon: bool = True,
        adaptive_pe: float = RTVS_ADAPTIVE_PE,
        adaptive_horizon_value: float = RTVS_ADAPTIVE_HORIZON,
        iterations: int = 5,
        n_samples: int = RTVS_N_SAMPLES,
        lr: float = RTVS_LR,
        betas: tuple[float, float] = RTVS_BETAS,
        dropout: float = RTVS_DROPOUT,
        dropout_at_selection: bool = False,
        hidden: tuple[int, int] = (512, 256),
        init_mu: float = RTVS_INIT_MU,
        init_sigma: float = RTVS_INIT_SIGMA,
        elite: int = 0,
        elite_min_sigma: float = 0.05,
        max_speed_m_s: float | None = 0.5,
        max_rate_rad_s: float | None = None,
        action_range: tuple[float, float] | None = (0.5, 0.5),
        damping: float = 0.01,
        normalise_loss: bool = True,
        dt_s: float = 0.1,
        stride: int = 8,
        depth: str | DepthProxy = "dfvs",
        depth_kw: dict[str, object] | None = None,
        depth_median_m: float | None = None,
        flow: str | FlowEstimator = "dis",
        flow_kw: dict[str, object] | None = None,
        prealign: bool = True,
        dof: DofSpec | str = "camera6",
        seed: int | None = 0,
        blas_threads: int | None = 1,
        vehicle_tau_s: float | None = None,
        level_error: bool = True,
        depth_baseline_steps: int = 1,
        selection: str = "best",
        delta_weight: float = 0.0,
    ) -> None:
        check_rtvs_options(dict(locals()))  # every option's range, one message each
        self.vehicle_tau_s = None if vehicle_tau_s is None else float(vehicle_tau_s)
        self.level_error = bool(level_error)
        self.depth_baseline_steps = int(depth_baseline_steps)
        self.selection = selection
        self.delta_weight = float(delta_weight)
        self.q_prev: np.ndarray | None = None
        if isinstance(dof, str):
            if dof == "camera6":
                dof = DofSpec.camera6()
            elif dof == "multirotor4":
                dof = DofSpec.multirotor4()
            else:
                raise ValueError(
                    f"RTVS.dof: expected 'camera6', 'multirotor4' or a DofSpec, got {dof!r}"
                )
        self.dof: DofSpec = dof
        self.horizon, self.adaptive_horizon = float(horizon), bool(adaptive_horizon)
        self.adaptive_pe, self.adaptive_horizon_value = (
            float(adaptive_pe),
            float(adaptive_horizon_value),
        )
        self.iterations, self.n_samples = int(iterations), int(n_samples)
        self.lr, self.betas = float(lr), (float(betas[0]), float(betas[1]))
        self.dropout, self.dropout_at_selection = float(dropout), bool(dropout_at_selection)
        self.hidden = (int(hidden[0]), int(hidden[1]))
        self.init_mu, self.init_sigma = float(init_mu), float(init_sigma)
        self.elite, self.elite_min_sigma = int(elite), float(elite_min_sigma)
        self.max_speed_m_s, self.max_rate_rad_s = max_speed_m_s, max_rate_rad_s
        self.action_range = action_range
        self.damping = float(damping)
        self.normalise_loss = bool(normalise_loss)
        self.blas_threads = blas_threads
        self.dt_s, self.stride, self.depth_median_m = float(dt_s), stride, depth_median_m
        # Flow, depth proxy and grid come from the shared pipeline (used piece by piece, so
        # that the depth flow can be de-rotated in between). The target flow is pre-aligned by
        # the global shift (large motions, see prealign.py); the depth flow between
        # consecutive frames is small and goes to the plain estimator.
        estimator: FlowEstimator = (
            FLOW_ESTIMATORS.create(
                flow, **(flow_kw or ({"preset": "medium"} if flow == "dis" else {}))
            )
            if isinstance(flow, str)
            else flow
        )
        self.prealign = bool(prealign)
        self.pipeline = ServoPipeline(
            flow=PhaseAlignedFlow(estimator) if self.prealign else estimator,
            depth=depth,
            stride=int(stride),
            depth_kw=depth_kw,
            depth_flow=estimator,
        )
        self.reset(seed)

    # -- state -------------------------------------------------------------------------------

    def reset(self, seed: int | None = None) -> None:
        """New network, optimiser and sampling distribution; ``seed`` fixes all randomness."""
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.net = DirectionalNet(self.dof.n_dof, self.rng, self.hidden, self.dropout)
        self.adam = Adam(self.net.theta, self.lr, self.betas)
        self.mu = np.full(NOISE_DIM, self.init_mu)
        self.sigma = np.full(NOISE_DIM, self.init_sigma)
        self.n_steps = 0
        self.q_prev = None
        reset_depth = getattr(self.pipeline.depth, "reset", None)
        if callable(reset_depth):
            reset_depth()

    @property
    def flow(self) -> FlowEstimator:
        """The flow estimator (the target flow wraps it in :class:`PhaseAlignedFlow`)."""
        return self.pipeline.depth_flow

    @property
    def depth(self) -> DepthProxy:
        return self.pipeline.depth

    def horizon_for(self, pe: float) -> float:
        if self.adaptive_horizon and pe < self.adaptive_pe:
            return self.adaptive_horizon_value
        return self.horizon

    # -- the pieces of a step ---------------------------------------------------------------------

    def depth_at(
        self,
        obs: ServoObservation,
        grid: SampleGrid,
        R_prev_cur: np.ndarray | None,
        c_prev_in_cur_m: np.ndarray | None = None,
    ) -> np.ndarray:
        """Depth (N,) at the grid for the current frame; see :mod:`depth`."""
        cur = obs.current
        if R_prev_cur is None:
            z = depth_at_grid(self.depth, grid, cur, obs.previous, self.pipeline.depth_flow)
            return self._rescale_depth(np.asarray(z, dtype=np.float64))
        depth = self.depth
        if isinstance(depth, MotionDepth) and obs.previous is not None:
            if c_prev_in_cur_m is not None:  # else no camera motion known: the last estimate
                K = cur.intrinsics
                fn = self._depth_flow_at(obs, grid, R_prev_cur) / np.array([K.fx, K.fy])
                depth.update(grid.x, grid.y, fn, c_prev_in_cur_m)
            return self._rescale_depth(np.asarray(depth(grid.n), dtype=np.float64))
        depth_true = None
        if cur.depth_m is not None:
            dm = np.asarray(cur.depth_m)
            if dm.shape != cur.rgb.shape[:2]:
                raise ValueError(
                    f"obs.current.depth_m: shape {dm.shape} does not match the image {cur.rgb.shape[:2]}"
                )
            depth_true = grid.sample(dm).astype(np.float64)
        m = None
        if depth.needs_flow and obs.previous is not None:
            m = np.linalg.norm(self._depth_flow_at(obs, grid, R_prev_cur), axis=1)
        z = np.asarray(depth(grid.n, m, depth_true), dtype=np.float64)
        return self._rescale_depth(z)

    def _depth_flow_at(
        self, obs: ServoObservation, grid: SampleGrid, R_prev_cur: np.ndarray
    ) -> np.ndarray:
        """Flow current -> previous frame at the grid (N, 2) px, the rotation between the two
        cameras removed (flow cur -> prev: src = cur, dst = prev, R_src_dst = R_cur_prev)."""
        assert obs.previous is not None
        cur = obs.current
        h, w = cur.rgb.shape[:2]
        f_prev = check_flow(
            "flow current->previous", self.pipeline.depth_flow(cur.rgb, obs.previous.rgb), h, w
        )
        uv = grid.sample(f_prev.uv_px).astype(np.float64)
        return derotate_flow_at(grid.u_px, grid.v_px, uv, cur.intrinsics, R_prev_cur.T)

    def motion_scale(self) -> np.ndarray:
        """Per-step motion (m, rad) of a network output of 1, per DoF (n,)."""
        sc = np.ones(self.dof.n_dof)
        if self.action_range is not None:
            sc[:3] = self.action_range[0] * self.dt_s
            sc[3:] = self.action_range[1] * self.dt_s
        return sc

    def _rescale_depth(self, z: np.ndarray) -> np.ndarray:
        if self.depth_median_m is None:
            return z
        return z * (self.depth_median_m / float(np.median(z)))

    def quadratic_model(
        self,
        target_flow_px: np.ndarray,
        grid: SampleGrid,
        depth_m: np.ndarray,
        R_level_body: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, float]:
        """``G = A^T A``, ``b = A^T f``, ``c = f^T f`` for ``A = L_px J`` and the flow (N, 2)."""
        K = grid.intrinsics
        L = interaction_matrix(grid.x, grid.y, depth_m)
        L[0::2] *= K.fx
        L[1::2] *= K.fy
        A = L @ self.dof.jacobian(R_level_body) if self.dof.kind != "camera6" else L
        A = A * self.motion_scale()[None, :]
        f = np.asarray(target_flow_px, dtype=np.float64).reshape(-1)
        return A.T @ A, A.T @ f, float(f @ f)

    def optimise(self, loss: QuadraticLoss) -> tuple[np.ndarray, dict[str, float]]:
        """Adam steps on the network, then the best of a fresh batch: (action a (n,), info)."""
        if self.selection == "lsq":
            value_a = exact_minimiser(loss)
            value = float(loss(value_a[None, :])[0])
            return value_a, {"loss_best": value, "loss_best_sample": value, "loss_mean": value}
        S = self.n_samples
        train_rng = self.rng if self.dropout > 0 else None
        if not np.all(np.isfinite(self.net.theta)):  # never fly on a broken network: renew it
            self.net = DirectionalNet(self.dof.n_dof, self.rng, self.hidden, self.dropout)
            self.adam = Adam(self.net.theta, self.lr, self.betas)
        for _ in range(self.iterations):
            x = self.rng.normal(self.mu, self.sigma, size=(S, NOISE_DIM))
            a, cache = self.net.forward(x, train_rng)
            self.net.backward(loss.grad(a), cache)
            self.adam.step(self.net.grad)
        x = self.rng.normal(self.mu, self.sigma, size=(S, NOISE_DIM))
        a, _ = self.net.forward(x, self.rng if self.dropout_at_selection else None)
        losses = loss(a)
        order = np.argsort(losses, kind="stable")
        best = int(order[0])
        chosen, chosen_loss = a[best], float(losses[best])
        if self.selection == "mean":  # the network at the distribution's mean (no draw)
            a_mean, _ = self.net.forward(self.mu[None, :], None)
            chosen, chosen_loss = a_mean[0], float(loss(a_mean)[0])
        if self.elite > 0:
            xe = x[order[: self.elite]]
            self.mu = xe.mean(axis=0)
            self.sigma = np.maximum(xe.std(axis=0), self.elite_min_sigma)
        info = {
            "loss_best": chosen_loss,
            "loss_best_sample": float(losses[best]),
            "loss_mean": float(losses.mean()),
        }
        return chosen.astype(np.float64), info

    # -- the step ---------------------------------------------------------------------------

    def step(
        self,
        obs: ServoObservation,
        *,
        R_prev_cur: np.ndarray | None = None,
        R_cur_goal: np.ndarray | None = None,
        R_level_body: np.ndarray | None = None,
        c_prev_in_cur_m: np.ndarray | None = None,
        q_now: np.ndarray | None = None,
    ) -> ServoOutput:
        t0 = time.perf_counter()
        check_observation(obs)
        R_prev_cur = check_rotation("R_prev_cur", R_prev_cur)
        R_cur_goal = check_rotation("R_cur_goal", R_cur_goal)
        R_level_body = check_rotation("R_level_body", R_level_body)
        cur = obs.current
        K = cur.intrinsics
        grid = self.pipeline.grid_for(K)

        # 1. target flow current -> goal at the grid
        t = time.perf_counter()
        flow_goal = self.pipeline.target_flow(obs)
        f_star = grid.sample(flow_goal.uv_px).astype(np.float64)
        if R_cur_goal is not None:
            f_star = derotate_flow_at(grid.u_px, grid.v_px, f_star, K, R_cur_goal)
        t_flow = time.perf_counter() - t

        # 2. depth at the grid (its flow time counts as depth)
        t = time.perf_counter()
        c_prev = None if c_prev_in_cur_m is None else np.asarray(c_prev_in_cur_m, dtype=np.float64)
        if c_prev is not None and (c_prev.shape != (3,) or not np.all(np.isfinite(c_prev))):
            raise ValueError(f"c_prev_in_cur_m: expected a finite 3-vector, got {c_prev}")
        z = self.depth_at(obs, grid, R_prev_cur, c_prev)
        t_depth = time.perf_counter() - t

        # 3. interaction matrix in the commandable DoF, reduced to the quadratic model
        t = time.perf_counter()
        G, b, c = self.quadratic_model(f_star, grid, z, R_level_body)
        pe = pe_raw = fast_photometric_error(cur.rgb, obs.goal_rgb)
        if R_cur_goal is not None and self.level_error:  # the tilt is not the servo's error
            pe = fast_photometric_error(levelled(cur.rgb, K, R_cur_goal), obs.goal_rgb)
        H = H0 = self.horizon_for(pe)
        c_px2 = c
        if self.vehicle_tau_s is not None and q_now is not None:
            q_now = self.dof.check_q(np.asarray(q_now, dtype=np.float64))
            a_now = q_now * self.dt_s / self.motion_scale()
            b, c, H = carry_on(G, b, c, H, self.dt_s, self.vehicle_tau_s, a_now)
        if self.damping > 0:  # Levenberg-Marquardt's diagonal damping of the fit
            G = G + self.damping * np.diag(np.diag(G))
        if self.normalise_loss:  # the loss of not moving is about 1: see the class doc
            # floored at a 0.01 px rms flow: a subgoal already reached (no flow) with the
            # vehicle still moving otherwise divides by ~0 and the network's weights blow up
            scale = max(c_px2, c, 1e-4 * grid.n)
            G, b, c = G / scale, b / scale, c / scale
        if self.delta_weight > 0 and self.q_prev is not None:
            k = self.motion_scale() / self.dt_s  # q = k a
            G, b, c = move_suppression(G, b, c, H, self.delta_weight * k * k, self.q_prev / k)
        loss = QuadraticLoss(G, b, c, H)
        t_inter = time.perf_counter() - t

        # 4. network + Adam, best sample (tiny products: one BLAS thread, see blas_threads)
        t = time.perf_counter()
        with limit_blas_threads(self.blas_threads):
            a, info = self.optimise(loss)
        t_opt = time.perf_counter() - t

        # 5. per-step motion -> twist, speed caps
        q = a * self.motion_scale() / self.dt_s
        q = cap_translation(q, self.max_speed_m_s)
        if self.max_rate_rad_s is not None:
            rate = float(np.linalg.norm(q[3:]))
            if rate > self.max_rate_rad_s:
                q = q * (self.max_rate_rad_s / rate)
        self.n_steps += 1
        self.q_prev = q.copy()
        try:  # diagnostics: the loss of the exact minimiser (what the network approximates)
            a_lsq = np.linalg.solve(G, b) / H
            loss_lsq = float(loss(a_lsq[None, :])[0])
        except np.linalg.LinAlgError:
            loss_lsq = float("nan")
        info.update(
            {
                "horizon": H0,
                "horizon_effective": H,
                "loss_zero": loss.c,
                "loss_lsq": loss_lsq,
                "n_points": float(grid.n),
                "flow_goal_rms_px": float(np.sqrt(c_px2 / grid.n)),
                "depth_median": float(np.median(z)),
                "step": float(self.n_steps),
                "pe_raw": pe_raw,
            }
        )
        timings = {"flow": t_flow, "depth": t_depth, "interaction": t_inter, "optimisation": t_opt}
        return finish_output(self.dof.to_twist(q), pe, timings, t0, info)


CONTROLLERS.register("rtvs")(RTVS)
