"""The ``reach_warp`` foresight: its geometry against real renders of the simulated xArm,
tiny models built from a config through the real backend, and the reach-poses dataset
and training on a tiny rendered set."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import numpy as np
import pytest

from i2s_flight.foresight.base import FORESIGHTS, ForesightError, Observation
from i2s_flight.foresight.reach_geometry import (
    ReachParams,
    matrix_to_rotvec,
    rotation_error,
    rotvec_to_matrix,
    warp_view,
)
from i2s_flight.types import Frame

torch = pytest.importorskip("torch")


def _pe(a: np.ndarray, b: np.ndarray) -> float:
    d = a.astype(np.float64) - b.astype(np.float64)
    return float((d * d).sum() / (a.shape[0] * a.shape[1]))


@pytest.fixture(scope="module")
def sim():
    from manipulation.xarm_sim import XArmSim

    s = XArmSim("red_cube", 1_000_000, image_size=64)
    yield s
    s.close()


def test_params_round_trip_and_steps_follow_the_straight_path() -> None:
    rng = np.random.default_rng(3)
    T = np.eye(4)
    T[:3, :3] = rotvec_to_matrix(rng.normal(size=3) * 0.5)
    T[:3, 3] = rng.normal(size=3)
    G = T.copy()
    G[:3, :3] = T[:3, :3] @ rotvec_to_matrix(np.array([0.1, -0.2, 0.05]))
    G[:3, 3] += np.array([0.1, 0.2, -0.15])
    p = ReachParams.between(T, G, 0.15)
    assert np.allclose(T @ p.T_cur_goal(), G, atol=1e-9)
    assert np.allclose(T @ p.T_cur_next(1.0), G, atol=1e-9)
    assert ReachParams.from_array(p.to_array()).to_array() == pytest.approx(p.to_array())
    f = p.step_fraction(0.1, 0.2)
    assert f == pytest.approx(0.1 / p.distance_m)  # 0.27 m and 0.23 rad: the metres bind
    half = p.T_cur_next(f)
    assert np.linalg.norm(half[:3, 3]) == pytest.approx(0.1)
    assert np.linalg.norm(matrix_to_rotvec(half[:3, :3])) == pytest.approx(f * p.angle_rad)
    assert rotation_error(np.zeros(3), np.array([0.0, 0.0, 0.3])) == pytest.approx(0.3)
    with pytest.raises(ValueError, match="non-finite"):
        ReachParams.from_array(np.array([np.nan] * 7))


def test_the_true_numbers_warp_the_wrist_view_close_to_the_next_one(sim) -> None:
    """Warping a rendered wrist view by the target plane's homography lands much closer to
    the view rendered one oracle step on than the view itself (the editor's ceiling)."""
    from i2s_flight.foresight.reach_geometry import ReachParams

    copy, warped = [], []
    for task in ("red_cube", "charger", "window"):
        world = sim.reset(task, 1_000_000)
        goal = sim.T_base_cam_goal
        vp = np.asarray(world["view_point_m"])
        standoff = float((goal[:3, :3].T @ (vp - goal[:3, 3]))[2])
        assert 0.1 < standoff < 0.2
        for T in sim.expert_path().poses(4)[:3]:
            p = ReachParams.between(T, goal, standoff)
            f = p.step_fraction(0.1, 0.2)
            cur = sim.render_at(T, "wrist", with_depth=False)
            nxt = sim.render_at(T @ p.T_cur_next(f), "wrist", with_depth=False).rgb
            copy.append(_pe(cur.rgb, nxt))
            warped.append(_pe(warp_view(cur.rgb, p, f, cur.intrinsics.K), nxt))
    assert np.mean(warped) < 0.5 * np.mean(copy), (warped, copy)


def _tiny_model(
    folder: Path, mean: tuple[float, ...], views: int = 2, pose_inputs: int = 0
) -> Path:
    from i2s_flight.foresight.reach_geometry import PARAM_NAMES
    from i2s_flight.foresight.warp_model import (
        REACH_MODEL_KIND,
        WarpNet,
        WarpNetConfig,
        save_warp_model,
    )

    torch.manual_seed(0)
    cfg = WarpNetConfig(
        size=32,
        channels=(4, 8),
        hidden=16,
        prompts=("reach the red cube",),
        target_mean=mean,
        target_std=(1e-9,) * 7,  # the output is the mean: a model that says what we choose
        kind=REACH_MODEL_KIND,
        params=PARAM_NAMES,
        views=views,
        pose_inputs=pose_inputs,
    )
    return save_warp_model(WarpNet(cfg), folder)


def _frame(sim, camera: str = "wrist") -> Frame:
    f = sim.render(camera)
    return Frame(rgb=f.rgb, stamp_s=1.0, intrinsics=f.intrinsics)  # nothing privileged


def _imagine(backend, obs: Observation):
    async def go():
        try:
            await backend.load()
            return await backend.imagine(obs, "reach the red cube")
        finally:
            await backend.close()

    return asyncio.run(go())


def test_the_backend_warps_toward_the_predicted_pose_and_arrives(sim, tmp_path: Path) -> None:
    sim.reset("red_cube", 1_000_001)
    obs = Observation(_frame(sim), (_frame(sim, "overhead"),))
    far = _tiny_model(tmp_path / "far", (0.0, 0.0, 0.2, 0.0, 0.0, 0.0, 0.15))
    backend = FORESIGHTS.create("reach_warp", model_dir=str(far))
    assert backend.privileged is False
    sub = _imagine(backend, obs)
    assert sub.info["arrived"] is False and sub.info["fraction"] == pytest.approx(0.5)
    assert sub.rgb.shape == obs.rgb.shape and _pe(sub.rgb, obs.rgb) > 100  # zoomed in
    near = _tiny_model(tmp_path / "near", (0.0, 0.0, 0.005, 0.0, 0.0, 0.0, 0.15))
    sub = _imagine(FORESIGHTS.create("reach_warp", model_dir=str(near)), obs)
    assert sub.info["arrived"] is True and np.array_equal(sub.rgb, obs.rgb)


def test_the_backend_refuses_what_it_cannot_edit(sim, tmp_path: Path) -> None:
    sim.reset("red_cube", 1_000_001)
    model = _tiny_model(tmp_path / "m", (0.0, 0.0, 0.2, 0.0, 0.0, 0.0, 0.15))
    with pytest.raises(ForesightError, match="multi-view"):
        _imagine(FORESIGHTS.create("reach_warp", model_dir=str(model)), Observation(_frame(sim)))
    with pytest.raises(ForesightError, match="not a reach_warp model"):
        FORESIGHTS.create("reach_warp", model_dir="models/door_cross")
    with pytest.raises(ForesightError, match="not a warp model"):
        FORESIGHTS.create("warp", model_dir=str(model))
    with pytest.raises(ForesightError, match="step_m must be > 0"):
        FORESIGHTS.create("reach_warp", model_dir=str(model), step_m=0.0)
    posed = _tiny_model(tmp_path / "pose", (0.0, 0.0, 0.2, 0.0, 0.0, 0.0, 0.15), pose_inputs=12)
    obs = Observation(_frame(sim), (_frame(sim, "overhead"),))
    with pytest.raises(ForesightError, match="reads the arm's wrist-camera pose"):
        _imagine(FORESIGHTS.create("reach_warp", model_dir=str(posed)), obs)
    obs = Observation(obs.frame, obs.aux_frames, camera_pose=sim.T_base_cam())  # kinematics
    sub = _imagine(FORESIGHTS.create("reach_warp", model_dir=str(posed)), obs)
    assert sub.info["arrived"] is False
    single = _tiny_model(tmp_path / "one", (0.0, 0.0, 0.2, 0.0, 0.0, 0.0, 0.15), views=1)
    sub = _imagine(FORESIGHTS.create("reach_warp", model_dir=str(single)), Observation(_frame(sim)))
    assert sub.info["arrived"] is False


def test_dataset_and_training_on_a_tiny_rendered_set(tmp_path: Path) -> None:
    from i2s_flight.datasets.poses import load_reach_poses
    from i2s_flight.foresight.reach_warp_train import ReachWarpTrainConfig, train_reach_warp
    from manipulation.dataset_reach_poses import ReachPosesConfig, generate_reach_poses

    train, val = tmp_path / "train", tmp_path / "val"
    assert (
        generate_reach_poses(train, ReachPosesConfig(seeds=1, samples=4), progress=lambda s: None)
        > 0
    )
    n = generate_reach_poses(val, ReachPosesConfig(seeds=1, seed_start=1_000_000, samples=4))
    ds = load_reach_poses(train)
    assert len(ds["overhead"]) == 5 and ds["scene_of"].max() == 4  # one scene per task
    assert ds["images"].shape[0] == ds["targets"].shape[0] == len(ds["tasks"]) == 20
    assert np.all((ds["targets"][:, 6] > 0.14) & (ds["targets"][:, 6] < 0.19))  # standoffs
    with pytest.raises(ValueError, match="other arguments"):
        generate_reach_poses(train, ReachPosesConfig(seeds=1, samples=5), progress=lambda s: None)
    with pytest.raises(ValueError, match="straddle"):
        ReachPosesConfig(seeds=2, seed_start=999_999)
    cfg = ReachWarpTrainConfig(steps=6, batch_size=8, threads=1, channels=(4, 8), hidden=16)
    report = train_reach_warp(train, tmp_path / "run", cfg, val=val, progress=lambda s: None)
    assert report["steps"] == 6 and report["val"]["pairs"] == n
    assert report["val"]["warp_true"]["of_copy"] < 0.6
    config = json.loads((tmp_path / "run" / "model" / "config.json").read_text())
    assert config["kind"] == "i2s-reach-warp" and config["views"] == 2
    with pytest.raises(ValueError, match="train on seeds < 1,000,000"):
        train_reach_warp(val, tmp_path / "bad", cfg, progress=lambda s: None)
