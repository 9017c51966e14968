"""Flow IBVS (Gauss-Newton) and Levenberg-Marquardt: signs, exact recovery, goal direction."""

from __future__ import annotations

import numpy as np
import pytest

import i2s_flight.servo.ibvs  # noqa: F401  (registers "ibvs", "lm")
from i2s_flight.servo.base import CONTROLLERS, ServoObservation
from i2s_flight.servo.common import pinv_solve, solve_damped
from i2s_flight.servo.ibvs import FlowIBVS
from i2s_flight.servo.interaction import interaction_matrix, make_grid, predicted_flow_px
from i2s_flight.types import FlowField, Frame
from tests.core._vision import K128, cosine, frame_at, motion_pairs


def _flow_of_twist(v6: np.ndarray, depth_m: float = 2.0) -> FlowField:
    """A dense flow whose value at every pixel is exactly L v (pixels), constant depth."""
    grid = make_grid(K128, stride=1, margin_px=0)
    L = interaction_matrix(grid.x, grid.y, depth_m)
    uv = predicted_flow_px(L, v6, K128).reshape(K128.height, K128.width, 2)
    return FlowField(uv.astype(np.float32), method="exact")


@pytest.mark.parametrize("name", ["ibvs", "lm"])
def test_recovers_the_twist_that_generated_the_target_flow(name: str) -> None:
    v_true = np.array([0.1, -0.05, 0.2, 0.02, -0.03, 0.04])
    cur = frame_at([0, 0, 0])
    obs = ServoObservation(cur, cur.rgb, flow_to_goal=_flow_of_twist(v_true))
    kw = {"mu": 0.0} if name == "lm" else {}
    ctrl = CONTROLLERS.create(name, gain=0.5, depth="constant", depth_kw={"value_m": 2.0}, **kw)
    v = ctrl.step(obs).twist.as_vector()
    np.testing.assert_allclose(v, 0.5 * v_true, atol=1e-5)  # f* = L v* -> v = gain v*


def test_lm_damping_is_diagonal() -> None:
    rng = np.random.default_rng(0)
    L = rng.normal(size=(40, 6)) * [1, 1, 1, 5, 5, 5]
    e = rng.normal(size=40)
    mu = 0.5
    H = L.T @ L
    expected = np.linalg.solve(H + mu * np.diag(np.diag(H)), L.T @ e)
    np.testing.assert_allclose(solve_damped(H, L.T @ e, mu), expected)
    upstream_bug = np.linalg.solve(H + mu * np.diag(H)[None, :], L.T @ e)  # a row on every row
    assert not np.allclose(expected, upstream_bug)
    ctrl = FlowIBVS(gain=2.0, mu=mu)
    np.testing.assert_allclose(ctrl.solve(L, e), -2.0 * expected)


@pytest.mark.parametrize("rank", [6, 4])
def test_pinv_solve_equals_pinv_of_L(rank: int) -> None:
    rng = np.random.default_rng(rank)
    L = rng.normal(size=(60, rank)) @ rng.normal(size=(rank, 6))
    e = rng.normal(size=60)
    np.testing.assert_allclose(pinv_solve(L.T @ L, L.T @ e), np.linalg.pinv(L) @ e, atol=1e-8)
    np.testing.assert_array_equal(pinv_solve(np.zeros((6, 6)), np.zeros(6)), 0.0)


def _goal_obs(motion: np.ndarray) -> tuple[ServoObservation, np.ndarray]:
    cur = frame_at([0, 0, 0])
    goal = frame_at(motion[:3], motion[3:])
    return ServoObservation(cur, goal.rgb), motion


@pytest.mark.parametrize("name", ["ibvs", "lm"])
@pytest.mark.parametrize(
    "motion",
    motion_pairs(3, 0.06, 0.0, seed=1) + motion_pairs(3, 0.06, 0.03, seed=2),
    ids=[f"t{i}" for i in range(3)] + [f"tw{i}" for i in range(3)],
)
def test_twist_points_toward_the_goal_with_true_depth(name: str, motion: np.ndarray) -> None:
    obs, truth = _goal_obs(motion)
    out = CONTROLLERS.create(name, depth="true").step(obs)
    v = out.twist.as_vector()
    assert out.twist.frame == "camera"
    assert cosine(v, truth) > 0.8, (v, truth)
    assert cosine(v[:3], truth[:3]) > 0.8


def test_flow_depth_proxy_runs_end_to_end_with_a_previous_frame() -> None:
    prev = frame_at([0.0, 0.0, -0.04])
    cur = frame_at([0.0, 0.0, 0.0])
    goal = frame_at([0.0, 0.0, 0.06])
    out = CONTROLLERS.create("ibvs", depth="rtvs").step(
        ServoObservation(cur, goal.rgb, previous=prev)
    )
    v = out.twist.as_vector()
    assert np.all(np.isfinite(v))
    assert v[2] > 0 and abs(v[2]) > 3 * np.linalg.norm(v[:2])  # forward, toward the goal


def test_gain_scales_and_speed_cap_limits() -> None:
    obs, _ = _goal_obs(np.array([0.0, 0.0, 0.06, 0, 0, 0]))
    v1 = CONTROLLERS.create("ibvs", depth="true", gain=1.0).step(obs).twist.as_vector()
    v2 = CONTROLLERS.create("ibvs", depth="true", gain=2.0).step(obs).twist.as_vector()
    np.testing.assert_allclose(v2, 2 * v1)
    capped = CONTROLLERS.create("ibvs", depth="true", gain=2.0, max_speed_m_s=0.01).step(obs)
    assert np.linalg.norm(capped.twist.v_m_s) == pytest.approx(0.01)


def test_timings_and_options() -> None:
    obs, _ = _goal_obs(np.array([0.02, 0.0, 0.05, 0, 0, 0]))
    out = CONTROLLERS.create("lm", depth="true").step(obs)
    assert set(out.timings_s) == {"flow", "depth", "interaction", "optimisation", "total"}
    assert out.timings_s["total"] >= out.timings_s["flow"] > 0
    assert out.photometric_error > 0
    with pytest.raises(ValueError, match="takes no 'mu'"):
        CONTROLLERS.create("ibvs", mu=0.1)
    with pytest.raises(ValueError, match="gain"):
        CONTROLLERS.create("lm", gain=-1.0)


def test_nan_in_computed_flow_is_rejected() -> None:
    class NanFlow:
        name = "nan"

        def __call__(self, a_rgb: np.ndarray, b_rgb: np.ndarray) -> FlowField:
            uv = np.zeros((*a_rgb.shape[:2], 2), np.float32)
            uv[3, 4] = np.nan
            return FlowField(uv, method=self.name)

    cur = frame_at([0, 0, 0])
    ctrl = FlowIBVS(flow=NanFlow(), depth="constant")
    with pytest.raises(ValueError, match="non-finite"):
        ctrl.step(ServoObservation(cur, cur.rgb))


def test_frame_helper_is_consistent() -> None:
    f = frame_at([0, 0, 0])
    assert isinstance(f, Frame) and f.depth_m is not None and f.depth_m.shape == (128, 128)


@pytest.fixture(scope="module")
def door_views():
    """Renders of the PyBullet door world 2 m before the door (skipped without sitl)."""
    pb = pytest.importorskip("pybullet")
    try:
        from i2s_flight.frames import CameraMount
        from sitl.camera import CameraRenderer, CameraSpec, T_ned_cam
        from sitl.world import build_world
    except ImportError as exc:
        pytest.skip(f"sitl world not available: {exc}")
    from i2s_flight.servo.synthetic import pose_from_motion

    client = pb.connect(pb.DIRECT)
    try:
        world = build_world("door-easy", 1, client)
        assert world.door is not None
        mount = CameraMount()
        spec = CameraSpec(width=128, height=128, mount=mount)
        renderer = CameraRenderer(world, spec)
        p_cam = world.door.center_ned_m - 2.0 * np.asarray(world.door.normal_ned, dtype=float)
        T0 = T_ned_cam(p_cam - np.asarray(mount.offset_frd_m), np.array([1.0, 0, 0, 0]), mount)
        rgb, depth = renderer.render(T0)
        current = Frame(rgb, 0.0, spec.intrinsics, depth_m=depth)
        motions = motion_pairs(2, 0.08, 0.0, seed=1) + motion_pairs(2, 0.08, 0.03, seed=2)
        goals = [renderer.render(T0 @ pose_from_motion(m[:3], m[3:]))[0] for m in motions]
    finally:
        pb.disconnect(client)
    return current, list(zip(goals, motions, strict=True))


@pytest.mark.parametrize("name", ["ibvs", "lm"])
def test_twist_points_toward_the_goal_in_the_door_world(name: str, door_views) -> None:
    current, pairs = door_views
    for goal_rgb, motion in pairs:
        v = CONTROLLERS.create(name, depth="true").step(ServoObservation(current, goal_rgb))
        assert cosine(v.twist.as_vector(), motion) > 0.8, (v.twist.as_vector(), motion)
