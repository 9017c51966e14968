"""RTVS: the numpy directional network and Adam, the quadratic loss, the controller."""

from __future__ import annotations

import numpy as np
import pytest

from i2s_flight.flow.dis import DISFlow
from i2s_flight.frames import CameraMount
from i2s_flight.servo.base import CONTROLLERS, Controller, ServoObservation
from i2s_flight.servo.directional_net import NOISE_DIM, Adam, DirectionalNet, QuadraticLoss
from i2s_flight.servo.dof import DofSpec
from i2s_flight.servo.interaction import interaction_matrix, make_grid
from i2s_flight.servo.prealign import PhaseAlignedFlow
from i2s_flight.servo.rtvs import RTVS
from i2s_flight.types import FlowField, Frame, Intrinsics
from tests.core._vision import frame_at

K = Intrinsics.from_fov(64, 64, 60.0)


# -- the network and Adam against torch -------------------------------------------------------


def _torch_twin(net: DirectionalNet):  # type: ignore[no-untyped-def]
    torch = pytest.importorskip("torch")
    p = net._p
    lins = [
        torch.nn.Linear(6, net.hidden[0]),
        torch.nn.Linear(*net.hidden),
        torch.nn.Linear(net.hidden[1], net.n_out),
    ]
    with torch.no_grad():
        for lin, (w, b) in zip(lins, (("W1", "b1"), ("W2", "b2"), ("W3", "b3")), strict=True):
            lin.weight.copy_(torch.from_numpy(p[w].T.copy()))
            lin.bias.copy_(torch.from_numpy(p[b].copy()))
    return torch, lins


def _torch_forward(torch, lins, x, m1, m2):  # type: ignore[no-untyped-def]
    h1 = torch.relu(lins[0](x)) * m1
    h2 = torch.relu(lins[1](h1)) * m2
    return 2.0 * torch.sigmoid(lins[2](h2)) - 1.0


def test_network_gradients_and_adam_match_torch() -> None:
    rng = np.random.default_rng(0)
    net = DirectionalNet(4, rng, hidden=(32, 16), dropout=0.6)
    torch, lins = _torch_twin(net)
    A = rng.normal(size=(40, 4))
    f = rng.normal(size=40)
    loss = QuadraticLoss(A.T @ A, A.T @ f, float(f @ f), h=3.0)
    params = [q for lin in lins for q in (lin.weight, lin.bias)]
    opt_t = torch.optim.Adam(params, lr=0.005, betas=(0.93, 0.999))
    adam = Adam(net.theta, lr=0.005, betas=(0.93, 0.999))
    for _ in range(4):
        x = rng.normal(0.5, 0.5, size=(16, NOISE_DIM))
        mask_rng = np.random.default_rng(int(rng.integers(1 << 30)))
        a, cache = net.forward(x, mask_rng)
        assert cache.m1 is not None and cache.m2 is not None
        xt = torch.from_numpy(x.astype(np.float32))
        at = _torch_forward(torch, lins, xt, torch.from_numpy(cache.m1), torch.from_numpy(cache.m2))
        np.testing.assert_allclose(a, at.detach().numpy(), atol=1e-5)
        # summed squared error of H * A a - f over all samples, as upstream's MSELoss(sum)
        At, ft = torch.from_numpy(A), torch.from_numpy(f)
        lt = ((3.0 * at.double() @ At.T - ft) ** 2).sum()
        np.testing.assert_allclose(loss(a).sum(), lt.item(), rtol=1e-6)
        opt_t.zero_grad()
        lt.backward()
        net.backward(loss.grad(a), cache)
        g_t = np.concatenate(
            [lins[0].weight.grad.numpy().T.ravel(), lins[0].bias.grad.numpy(),
             lins[1].weight.grad.numpy().T.ravel(), lins[1].bias.grad.numpy(),
             lins[2].weight.grad.numpy().T.ravel(), lins[2].bias.grad.numpy()]
        )  # fmt: skip
        np.testing.assert_allclose(net.grad, g_t, rtol=2e-4, atol=1e-3 * np.abs(g_t).max())
        opt_t.step()
        adam.step(net.grad)
        np.testing.assert_allclose(net._p["W2"], lins[1].weight.detach().numpy().T, atol=1e-5)
        np.testing.assert_allclose(net._p["b3"], lins[2].bias.detach().numpy(), atol=1e-5)


def test_quadratic_loss_is_the_summed_squared_flow_error() -> None:
    rng = np.random.default_rng(1)
    A = rng.normal(size=(50, 6))
    f = rng.normal(size=50)
    a = rng.normal(size=(7, 6))
    loss = QuadraticLoss(A.T @ A, A.T @ f, float(f @ f), h=6.0)
    direct = np.array([np.sum((6.0 * A @ ai - f) ** 2) for ai in a])
    np.testing.assert_allclose(loss(a), direct, rtol=1e-10)
    eps = 1e-6
    g = loss.grad(a)
    for i in range(6):
        da = np.zeros_like(a)
        da[:, i] = eps
        np.testing.assert_allclose(g[:, i], (loss(a + da) - loss(a - da)) / (2 * eps), rtol=1e-5)


def test_network_learns_a_fixed_quadratic() -> None:
    """Adam on the network drives the best sample's loss far below doing nothing."""
    rng = np.random.default_rng(2)
    A = rng.normal(size=(200, 6))
    a_true = np.array([0.3, -0.2, 0.1, 0.05, -0.1, 0.2])
    f = 6.0 * A @ a_true
    loss = QuadraticLoss(A.T @ A, A.T @ f, float(f @ f), h=6.0)
    net = DirectionalNet(6, rng)
    adam = Adam(net.theta)
    for _ in range(200):
        a, cache = net.forward(rng.normal(0.5, 0.5, size=(16, 6)), rng)
        net.backward(loss.grad(a), cache)
        adam.step(net.grad)
    a, _ = net.forward(rng.normal(0.5, 0.5, size=(16, 6)))
    best = a[np.argmin(loss(a))]
    assert loss(best[None])[0] < 0.01 * loss.c
    np.testing.assert_allclose(best, a_true, atol=0.05)


# -- the controller ------------------------------------------------------------------------


def _synthetic_obs(v_cam: np.ndarray, horizon: float, scale: np.ndarray) -> ServoObservation:
    """An observation whose target flow is exactly what the model predicts for ``v_cam``, for
    a scene of depths 1-4 m (on one plane, translation and rotation would look alike)."""
    rgb = np.full((K.height, K.width, 3), 128, np.uint8)
    depth = np.random.default_rng(5).uniform(1.0, 4.0, size=(K.height, K.width)).astype(np.float32)
    grid = make_grid(K, 1, 0)
    L = interaction_matrix(grid.x, grid.y, depth.reshape(-1))
    uv = (L @ (v_cam * scale * horizon)).reshape(K.height, K.width, 2) * np.array([K.fx, K.fy])
    frame = Frame(rgb, 0.0, K, depth_m=depth)
    return ServoObservation(frame, rgb, flow_to_goal=FlowField(uv.astype(np.float32)))


def _rtvs(**kw: object) -> RTVS:
    kw.setdefault("depth", "true")
    kw.setdefault("stride", 4)
    kw.setdefault("adaptive_horizon", False)
    return RTVS(**kw)  # type: ignore[arg-type]


def test_rtvs_recovers_the_twist_of_a_model_flow() -> None:
    """Given the flow that the twist v makes over the horizon, RTVS's action approaches v.

    The flows of (vy, wx) and of (vx, wy) differ little: what RTVS fits is the flow, so the
    flow is checked tightly and the twist less so.
    """
    ctrl = _rtvs(iterations=3)
    v_true = np.array([0.2, -0.1, 0.3, 0.1, -0.05, 0.15])  # m/s, rad/s
    obs = _synthetic_obs(v_true, ctrl.horizon, np.full(6, ctrl.dt_s))
    for _ in range(60):
        out = ctrl.step(obs)
    v = out.twist.as_vector()
    assert out.twist.frame == "camera"
    assert v @ v_true / (np.linalg.norm(v) * np.linalg.norm(v_true)) > 0.9, (v, v_true)
    assert out.info["loss_best"] < 0.02 * out.info["loss_zero"]
    grid = ctrl.pipeline.grid_for(K)
    assert obs.current.depth_m is not None
    L = interaction_matrix(grid.x, grid.y, grid.sample(obs.current.depth_m))
    f, f_true = L @ v, L @ v_true
    assert f @ f_true / (np.linalg.norm(f) * np.linalg.norm(f_true)) > 0.99


def test_rtvs_multirotor4_solves_in_four_dof() -> None:
    """A 4-DoF motion's flow: RTVS answers in body FRD with only a yaw rate."""
    mount = CameraMount(offset_frd_m=(0.1, 0.0, 0.0))
    dof = DofSpec.multirotor4(mount.T_body_cam)
    ctrl = _rtvs(dof=dof, iterations=3)
    q_true = np.array([0.3, 0.15, -0.1, 0.2])  # forward, right, down, yaw rate
    v_cam = dof.camera_twist(q_true)
    obs = _synthetic_obs(v_cam, ctrl.horizon, np.full(6, ctrl.dt_s))
    for _ in range(60):
        out = ctrl.step(obs)
    assert out.twist.frame == "body_frd"
    np.testing.assert_allclose(out.twist.w_rad_s[:2], 0.0)
    q = np.r_[out.twist.v_m_s, out.twist.w_rad_s[2]]
    assert q @ q_true / (np.linalg.norm(q) * np.linalg.norm(q_true)) > 0.9, (q, q_true)
    assert out.info["loss_best"] < 0.02 * out.info["loss_zero"]


def test_speed_caps() -> None:
    ctrl = _rtvs(max_speed_m_s=0.1, max_rate_rad_s=0.05)
    obs = _synthetic_obs(np.array([2.0, 1.0, 3.0, 1.0, 1.0, 1.0]), 10.0, np.full(6, 0.1))
    for _ in range(10):
        out = ctrl.step(obs)
        assert np.linalg.norm(out.twist.v_m_s) <= 0.1 + 1e-9
        assert np.linalg.norm(out.twist.w_rad_s) <= 0.05 + 1e-9


def _room_obs() -> tuple[ServoObservation, ServoObservation]:
    goal = frame_at(np.zeros(3), K=K)
    prev = frame_at(np.array([0.03, 0.0, 0.0]), K=K)
    cur = frame_at(np.array([0.06, -0.02, 0.04]), np.array([0.0, 0.02, 0.0]), K=K)
    return (
        ServoObservation(current=cur, goal_rgb=goal.rgb, previous=None),
        ServoObservation(current=cur, goal_rgb=goal.rgb, previous=prev),
    )


def test_same_seed_same_output_and_reset() -> None:
    first, second = _room_obs()

    def run(seed: int) -> list[np.ndarray]:
        ctrl = RTVS(seed=seed, depth="rtvs")
        return [ctrl.step(o).twist.as_vector() for o in (first, second, second)]

    a, b, c = run(7), run(7), run(8)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.allclose(a[-1], c[-1])
    ctrl = RTVS(seed=7, depth="rtvs")
    first_run = [ctrl.step(o).twist.as_vector() for o in (first, second)]
    ctrl.reset(7)
    again = [ctrl.step(o).twist.as_vector() for o in (first, second)]
    for x, y in zip(first_run, again, strict=True):
        np.testing.assert_array_equal(x, y)


def test_registered_and_a_controller() -> None:
    ctrl = CONTROLLERS.create("rtvs", horizon=8.0, adaptive_horizon=False, seed=1)
    assert isinstance(ctrl, RTVS) and isinstance(ctrl, Controller)
    out = ctrl.step(_room_obs()[1])
    assert set(out.timings_s) == {"flow", "depth", "interaction", "optimisation", "total"}
    assert out.timings_s["total"] >= out.timings_s["optimisation"] > 0
    assert out.photometric_error > 0 and np.all(np.isfinite(out.twist.as_vector()))
    assert out.info["horizon"] == 8.0


def test_adaptive_horizon_and_elite() -> None:
    obs = _room_obs()[1]
    pe = RTVS(adaptive_horizon=False).step(obs).photometric_error
    assert RTVS(adaptive_horizon=False).step(obs).info["horizon"] == 10.0
    adaptive = RTVS(adaptive_horizon=True, adaptive_pe=pe + 1.0)
    assert adaptive.step(obs).info["horizon"] == 6.0
    assert RTVS(adaptive_horizon=True, adaptive_pe=pe - 1.0).step(obs).info["horizon"] == 10.0
    plain = RTVS()
    plain.step(obs)
    np.testing.assert_array_equal(plain.mu, 0.5)  # upstream: the distribution never moves
    elite = RTVS(elite=4)
    elite.step(obs)
    assert not np.allclose(elite.mu, 0.5) and np.all(elite.sigma >= elite.elite_min_sigma)


def test_derotation_inputs() -> None:
    """With no rotation the de-rotated depth path equals the shared one; a rotation moves it."""
    obs = _room_obs()[1]
    base = RTVS(depth="dfvs", seed=3)
    plain = base.depth_at(obs, base.pipeline.grid_for(K), None)
    ident = base.depth_at(obs, base.pipeline.grid_for(K), np.eye(3))
    np.testing.assert_allclose(plain, ident, rtol=1e-9)
    from sitl.kinematic_sim import so3_exp

    rot = base.depth_at(obs, base.pipeline.grid_for(K), so3_exp(np.array([0.0, 0.03, 0.0])))
    assert not np.allclose(plain, rot)
    out = RTVS(seed=3).step(obs, R_prev_cur=np.eye(3), R_cur_goal=np.eye(3), R_level_body=np.eye(3))
    assert np.all(np.isfinite(out.twist.as_vector()))


def test_bad_input_raises_value_error() -> None:
    _, obs = _room_obs()
    ctrl = RTVS()
    cur = obs.current
    with pytest.raises(ValueError, match="goal_rgb"):
        ctrl.step(ServoObservation(cur, obs.goal_rgb[:32]))
    with pytest.raises(ValueError, match="goal_rgb"):
        ctrl.step(ServoObservation(cur, np.zeros((0, 0, 3), np.uint8)))
    with pytest.raises(ValueError, match="goal_rgb"):
        ctrl.step(ServoObservation(cur, obs.goal_rgb.astype(np.float32)))  # type: ignore[arg-type]
    nan_flow = np.zeros((K.height, K.width, 2), np.float32)
    nan_flow[3, 4] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        ctrl.step(ServoObservation(cur, obs.goal_rgb, flow_to_goal=FlowField(nan_flow)))
    with pytest.raises(ValueError, match="flow"):
        ctrl.step(ServoObservation(cur, obs.goal_rgb, flow_to_goal=FlowField(np.zeros((8, 8, 2)))))
    with pytest.raises(ValueError, match="previous"):
        small = Frame(cur.rgb[:32, :32].copy(), 0.0, Intrinsics.from_fov(32, 32, 60.0))
        ctrl.step(ServoObservation(cur, obs.goal_rgb, previous=small))
    with pytest.raises(ValueError, match="R_prev_cur"):
        ctrl.step(obs, R_prev_cur=np.eye(4))
    with pytest.raises(ValueError, match="R_cur_goal"):
        ctrl.step(obs, R_cur_goal=2.0 * np.eye(3))
    with pytest.raises(ValueError, match="depth_m"):
        bad_depth = Frame(cur.rgb, 0.0, K, depth_m=np.ones((3, 3), np.float32))
        RTVS(depth="true").step(ServoObservation(bad_depth, obs.goal_rgb))
    for kw in (
        {"horizon": 0.0},
        {"iterations": -1},
        {"n_samples": 0},
        {"elite": 17},
        {"dt_s": float("nan")},
        {"max_speed_m_s": -1.0},
        {"dof": "hexapod"},
        {"stride": 0},
        {"action_range": (0.5, -0.1)},
    ):
        with pytest.raises(ValueError):
            RTVS(**kw)  # type: ignore[arg-type]


def test_flow_backend_is_dis_medium_by_default() -> None:
    ctrl = RTVS()
    assert isinstance(ctrl.flow, DISFlow) and ctrl.flow.preset == "medium"
    assert (
        isinstance(ctrl.pipeline.flow, PhaseAlignedFlow) and ctrl.pipeline.flow.inner is ctrl.flow
    )
    assert ctrl.pipeline.depth_flow is ctrl.flow
    assert not isinstance(RTVS(prealign=False).pipeline.flow, PhaseAlignedFlow)


def test_phase_aligned_flow_recovers_a_large_shift() -> None:
    """A 30 px shift of a textured image: DIS alone loses it, the pre-aligned flow does not."""
    base = frame_at(np.zeros(3), K=Intrinsics.from_fov(128, 128, 60.0)).rgb
    shift = 30
    a = base[:, :96]
    b = base[:, shift : shift + 96]  # b(x) = a(x + 30): the content moved 30 px left
    inner = DISFlow("medium")
    plain = inner(a, b).uv_px[10:-10, 10:60]
    assert np.mean(np.abs(plain[..., 0] + shift) < 1.0) < 0.2  # DIS alone: lost
    aligned = PhaseAlignedFlow(inner)
    fa = aligned(a, b).uv_px[10:-10, 10:60]
    np.testing.assert_allclose(np.median(fa[..., 0]), -shift, atol=0.5)
    np.testing.assert_allclose(np.median(fa[..., 1]), 0.0, atol=0.5)
    assert aligned.last_shift_px[0] == pytest.approx(-shift, abs=1.0)
    # small motion: no pre-alignment, the inner flow as is
    same = aligned(a, a)
    assert aligned.last_shift_px == (0.0, 0.0)
    np.testing.assert_allclose(same.uv_px, inner(a, a).uv_px)
    with pytest.raises(ValueError, match="same size"):
        aligned(a, base)
    with pytest.raises(ValueError):
        PhaseAlignedFlow(inner, min_response=1.5)


def test_rtvs_modules_import_no_torch_or_simulator() -> None:
    """A companion computer may have no torch: RTVS, its network and DofSpec need none."""
    import subprocess
    import sys

    mods = [
        "i2s_flight.servo.rtvs",
        "i2s_flight.servo.directional_net",
        "i2s_flight.servo.dof",
        "i2s_flight.servo.prealign",
        "i2s_flight.frames",
    ]
    forbidden = ["diffusers", "mavsdk", "pybullet", "pymavlink", "sitl", "torch", "zenoh"]
    code = (
        "import importlib, sys\n"
        f"for m in {mods!r}: importlib.import_module(m)\n"
        "import i2s_flight.servo.rtvs as r\n"
        "r.RTVS(dof='multirotor4')\n"
        f"print(','.join(sorted(m for m in sys.modules if m.split('.')[0] in {forbidden!r})))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "", f"pulled in: {res.stdout.strip()}"


def test_target_flow_derotation_removes_an_uncommandable_tilt() -> None:
    """A goal seen from the same place with the camera tilted: with ``R_cur_goal`` the
    target flow (and so the motion asked for) vanishes."""
    from i2s_flight.frames import rotation_homography
    from sitl.kinematic_sim import so3_exp

    R_cur_goal = so3_exp(np.array([0.04, 0.0, -0.03]))
    H = rotation_homography(K, R_cur_goal.T)
    u, v = np.meshgrid(np.arange(K.width, dtype=float), np.arange(K.height, dtype=float))
    p = np.stack([u, v, np.ones_like(u)], -1) @ H.T
    uv = (p[..., :2] / p[..., 2:] - np.stack([u, v], -1)).astype(np.float32)
    rgb = np.full((K.height, K.width, 3), 100, np.uint8)
    obs = ServoObservation(Frame(rgb, 0.0, K), rgb, flow_to_goal=FlowField(uv))
    plain = RTVS(depth="constant").step(obs)
    derot = RTVS(depth="constant").step(obs, R_cur_goal=R_cur_goal)
    assert plain.info["flow_goal_rms_px"] > 1.0
    assert derot.info["flow_goal_rms_px"] < 1e-3


def test_fast_photometric_error_is_the_shared_definition() -> None:
    from i2s_flight.servo.photometric import photometric_error
    from i2s_flight.servo.rtvs import fast_photometric_error

    rng = np.random.default_rng(4)
    for shape in ((64, 64, 3), (48, 80, 3)):
        a = rng.integers(0, 256, size=shape, dtype=np.uint8)
        b = rng.integers(0, 256, size=shape, dtype=np.uint8)
        assert fast_photometric_error(a, b) == pytest.approx(photometric_error(a, b), rel=1e-12)
        assert fast_photometric_error(a, a) == 0.0


def test_blas_threads_limits_and_restores() -> None:
    from i2s_flight.servo import directional_net as dn

    api = dn._find_blas_api()
    if api is None:
        pytest.skip("numpy's OpenBLAS not found (another BLAS or not Linux)")
    setter, getter = api
    before = int(getter())  # type: ignore[operator]
    setter(2)  # type: ignore[operator]
    try:
        with dn.blas_threads(1):
            assert int(getter()) == 1  # type: ignore[operator]
        assert int(getter()) == 2  # type: ignore[operator]
        with dn.blas_threads(None):
            assert int(getter()) == 2  # type: ignore[operator]
    finally:
        setter(before)  # type: ignore[operator]
    with pytest.raises(ValueError, match="blas_threads"):
        RTVS(blas_threads=0)


def test_level_error_judges_the_view_at_the_goals_tilt() -> None:
    """The goal seen from the same place by a camera pitched 1.5 deg: a multirotor cannot
    command that tilt, so with ``R_cur_goal`` the error is the levelled view's (near 0)."""
    from i2s_flight.frames import rotation_homography
    from sitl.kinematic_sim import so3_exp

    goal = frame_at(np.zeros(3), K=K)
    R_cur_goal = so3_exp(np.array([np.radians(1.5), 0.0, 0.0]))
    import cv2

    H = rotation_homography(K, R_cur_goal)
    cur_rgb = cv2.warpPerspective(goal.rgb, H, (K.width, K.height), flags=cv2.INTER_LINEAR)
    obs = ServoObservation(Frame(cur_rgb, 0.0, K), goal.rgb)
    out = RTVS(depth="constant").step(obs, R_cur_goal=R_cur_goal)
    assert out.info["pe_raw"] > 500
    assert out.photometric_error < 0.2 * out.info["pe_raw"]
    off = RTVS(depth="constant", level_error=False).step(obs, R_cur_goal=R_cur_goal)
    assert off.photometric_error == off.info["pe_raw"] == out.info["pe_raw"]


def test_motion_depth_and_vehicle_lag_options() -> None:
    first, second = _room_obs()
    true_median = float(np.median(second.current.depth_m))
    ctrl = RTVS(depth="motion", depth_kw={"fallback_m": 2.0}, seed=1)
    assert ctrl.step(second).info["depth_median"] == 2.0  # no camera motion given: the prior
    # the previous camera centre in the current camera frame (the renders' poses)
    from sitl.kinematic_sim import so3_exp

    R_cur = so3_exp(np.array([0.0, 0.02, 0.0]))
    c_prev = R_cur.T @ (np.array([0.03, 0.0, 0.0]) - np.array([0.06, -0.02, 0.04]))
    out = ctrl.step(second, R_prev_cur=R_cur, c_prev_in_cur_m=c_prev)
    assert abs(out.info["depth_median"] - true_median) < 0.3 * true_median
    with pytest.raises(ValueError, match="c_prev_in_cur_m"):
        ctrl.step(second, R_prev_cur=R_cur, c_prev_in_cur_m=np.array([np.nan, 0, 0]))
    # the horizon model with the vehicle's lag shortens the effective horizon
    lag = RTVS(vehicle_tau_s=0.65, adaptive_horizon=False, dof="multirotor4", seed=2)
    out = lag.step(second, q_now=np.array([0.2, 0.0, 0.0, 0.0]))
    assert out.info["horizon"] == 10.0 and 0 < out.info["horizon_effective"] < 10.0
    still = RTVS(vehicle_tau_s=0.65, adaptive_horizon=False, dof="multirotor4", seed=2)
    assert still.step(second).info["horizon_effective"] == 10.0  # no velocity: plain model
    with pytest.raises(ValueError, match="vehicle_tau_s"):
        RTVS(vehicle_tau_s=0.0)
    with pytest.raises(ValueError, match="depth_baseline_steps"):
        RTVS(depth_baseline_steps=0)


def test_selection_mean_uses_the_network_at_the_mean_input() -> None:
    _, obs = _room_obs()
    best, mean = RTVS(seed=4), RTVS(seed=4, selection="mean")
    a, b = best.step(obs), mean.step(obs)
    # same draws and training (the mean pass draws nothing), a different chosen action
    assert a.info["loss_best_sample"] == b.info["loss_best_sample"]
    assert not np.allclose(a.twist.as_vector(), b.twist.as_vector())
    again = RTVS(seed=4, selection="mean").step(obs)
    np.testing.assert_array_equal(again.twist.as_vector(), b.twist.as_vector())
    with pytest.raises(ValueError, match="RTVS.selection"):
        RTVS(selection="median")


def test_a_reached_subgoal_with_the_vehicle_moving_keeps_the_network_finite() -> None:
    """Zero target flow (the subgoal is the view) while the vehicle still moves: the loss's
    normaliser is floored, so the network does not blow up (flights 1000019 and 1000023 of
    door-paper-warp-servo-128 aborted on NaN twists), and a broken network is renewed."""
    goal = frame_at(np.zeros(3), K=K)
    obs = ServoObservation(goal, goal.rgb, previous=goal)
    ctrl = RTVS(vehicle_tau_s=0.65, dof="multirotor4", depth="constant", seed=5)
    for _ in range(20):
        out = ctrl.step(obs, q_now=np.array([0.4, -0.1, 0.05, 0.1]))
        assert np.all(np.isfinite(out.twist.as_vector()))
    assert np.all(np.isfinite(ctrl.net.theta))
    ctrl.net.theta[:] = np.nan
    assert np.all(np.isfinite(ctrl.step(obs).twist.as_vector()))
