"""The ``warp`` foresight: its geometry against real renders, a tiny model built from a
config through the real backend, and training on a tiny rendered door-poses set."""

from __future__ import annotations

import asyncio
import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as pb
import pytest

from i2s_flight.foresight.base import FORESIGHTS, ForesightError, Observation
from i2s_flight.foresight.oracle import DoorGeometry, camera_rotation, expert_path
from i2s_flight.foresight.warp_geometry import (
    WarpParams,
    mirror,
    subgoal_homography,
    warp_target,
    warp_view,
)
from i2s_flight.frames import make_transform
from i2s_flight.types import Frame
from sitl.camera import CameraRenderer, CameraSpec
from sitl.world import build_world

torch = pytest.importorskip("torch")


def _pe(a: np.ndarray, b: np.ndarray) -> float:
    d = a.astype(np.float64) - b.astype(np.float64)
    return float((d * d).sum() / (a.shape[0] * a.shape[1]))


@pytest.fixture(scope="module")
def client():
    cid = pb.connect(pb.DIRECT)
    yield cid
    pb.disconnect(physicsClientId=cid)


def test_the_true_numbers_warp_the_view_close_to_the_next_one(client) -> None:
    """Warping a rendered view by the target's homography lands much closer to the view
    rendered at the target pose than the view itself is (the editor's ceiling)."""
    spec = CameraSpec(width=96, height=96)
    K = spec.intrinsics.K
    copy, warped = [], []
    for seed in (1_000_000, 1_000_001, 1_000_002):
        w = build_world("door", seed, client)
        assert w.door is not None
        door = DoorGeometry.from_json(w.door.to_json())
        r = CameraRenderer(w, spec)
        yaw = w.spawn_yaw_rad
        T = make_transform(
            camera_rotation(yaw, 0.0), np.array([0.1 * math.cos(yaw), 0.1 * math.sin(yaw), -1.2])
        )
        for _ in range(4):
            params = warp_target(T, door, w.door.wall_thickness_m)
            T_next = expert_path(T, door, spacing_m=0.6).waypoints[0]
            now, goal = r.render(T)[0], r.render(T_next)[0]
            copy.append(_pe(now, goal))
            warped.append(_pe(warp_view(now, params, K), goal))
            T = T_next
        w.remove()
    assert np.mean(warped) < 0.6 * np.mean(copy), (np.mean(warped), np.mean(copy))
    assert np.mean(np.array(warped) < np.array(copy)) >= 0.75


def test_no_motion_is_the_identity_and_mirroring_is_consistent() -> None:
    K = CameraSpec(width=64, height=64).intrinsics.K
    still = WarpParams(np.zeros(3), 0.0, 0.3, 2.0)
    np.testing.assert_allclose(subgoal_homography(still, K), np.eye(3), atol=1e-12)
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, size=(64, 64, 3), dtype=np.uint8)
    np.testing.assert_array_equal(warp_view(img, still, K), img)
    p = WarpParams(np.array([0.2, -0.05, 0.5]), 0.2, -0.4, 2.5)
    a = warp_view(img, p, K)
    b = warp_view(
        np.ascontiguousarray(img[:, ::-1]), WarpParams.from_array(mirror(p.to_array())), K
    )
    assert _pe(a, b[:, ::-1]) < 1.0
    # Moving forward magnifies the centre: a zoom, as flying at the wall does.
    fwd = subgoal_homography(WarpParams(np.array([0.0, 0.0, 0.5]), 0.0, 0.0, 2.0), K)
    fwd = fwd / fwd[2, 2]
    assert fwd[0, 0] < 1.0 and fwd[1, 1] < 1.0  # next pixels map inwards in the current view


def _tiny_model(folder: Path) -> Path:
    from i2s_flight.foresight.warp_model import WarpNet, WarpNetConfig, save_warp_model

    torch.manual_seed(0)
    cfg = WarpNetConfig(
        size=32,
        channels=(8, 8, 8),
        hidden=16,
        target_std=(0.1, 0.1, 0.3, 0.1, 0.5, 1.0),
        target_mean=(0, 0, 0.5, 0, 0, 2.5),
    )
    return save_warp_model(WarpNet(cfg), folder)


def _frame(size: int = 96, pose: bool = False) -> Frame:
    rng = np.random.default_rng(1)
    rgb = rng.integers(0, 255, size=(size, size, 3), dtype=np.uint8)
    return Frame(
        rgb=rgb, stamp_s=3.0, intrinsics=CameraSpec(width=size, height=size).intrinsics, index=4
    )


def test_the_backend_edits_an_unprivileged_frame(tmp_path: Path) -> None:
    model = _tiny_model(tmp_path / "m")
    fs = FORESIGHTS.create("warp", model_dir=str(model))
    assert fs.privileged is False

    async def go():
        await fs.load()  # type: ignore[attr-defined]
        frame = _frame()
        assert frame.pose_true is None and frame.depth_m is None
        sub = await fs.imagine(Observation(frame), "cross the door")
        with pytest.raises(ForesightError, match="trained for"):
            await fs.imagine(Observation(frame), "open the window")
        await fs.close()
        return frame, sub

    frame, sub = asyncio.run(go())
    assert sub.rgb.shape == frame.rgb.shape and sub.source == "warp" and sub.stamp_s == 3.0
    assert set(sub.info) >= {"arrived", "t_m", "dyaw_deg", "latency_s"}
    assert sub.info["arrived"] or not np.array_equal(sub.rgb, frame.rgb)  # it edited


def test_step_scale_cuts_the_move_and_keeps_the_wall(tmp_path: Path) -> None:
    K = CameraSpec(width=64, height=64).intrinsics.K
    p = WarpParams(np.array([0.2, -0.05, 0.5]), 0.2, -0.4, 2.5)
    half = p.scaled(0.5)
    np.testing.assert_allclose(half.t_m, [0.1, -0.025, 0.25])
    assert half.dyaw_rad == 0.1 and half.wall_heading_rad == -0.4 and half.wall_distance_m == 2.5
    # Half the move shifts the view's corners less than the whole move.
    corners = np.array([[0, 0, 1], [63, 0, 1], [0, 63, 1], [63, 63, 1]], dtype=float).T

    def shift_px(q: WarpParams) -> float:
        moved = subgoal_homography(q, K) @ corners
        return float(np.mean(np.linalg.norm(moved[:2] / moved[2] - corners[:2], axis=0)))

    assert 0.0 < shift_px(half) < 0.7 * shift_px(p)
    model = _tiny_model(tmp_path / "m")
    for bad in (0.0, 1.5, math.nan):
        with pytest.raises(ForesightError, match="step_scale"):
            FORESIGHTS.create("warp", model_dir=str(model), step_scale=bad)


def test_a_missing_or_foreign_model_folder_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ForesightError, match="train-foresight --kind warp"):
        FORESIGHTS.create("warp", model_dir=str(tmp_path / "nothing"))
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "config.json").write_text(json.dumps({"kind": "ip2p"}))
    with pytest.raises(ForesightError, match="not a warp model"):
        FORESIGHTS.create("warp", model_dir=str(tmp_path / "other"))


@pytest.mark.timeout(600)
def test_training_on_a_tiny_rendered_set_gives_a_model_that_flies_the_backend(
    tmp_path: Path,
) -> None:
    from i2s_flight.foresight.warp_train import WarpTrainConfig, train_warp
    from sitl.dataset_door_poses import DoorPosesConfig, generate_door_poses

    train, val = tmp_path / "train", tmp_path / "val"
    n = generate_door_poses(
        train, DoorPosesConfig(seeds=2, samples=6, size=32), progress=lambda s: None
    )
    assert n == 12
    generate_door_poses(
        val,
        DoorPosesConfig(seeds=1, seed_start=1_000_000, samples=6, size=32),
        progress=lambda s: None,
    )
    cfg = WarpTrainConfig(
        steps=30, batch_size=8, channels=(8, 8, 8), hidden=16, threads=1, checkpoint_every=10
    )
    report = train_warp(train, tmp_path / "run", cfg, val=val, progress=lambda s: None)
    assert report["steps"] == 30
    q = report["val"]
    assert q["pairs"] == 6 and q["warp_true"]["of_copy"] < 1.0
    assert {"copy", "zoom_1.15", "warp_true", "warp_model", "abs_error"} <= set(q)
    losses = [
        json.loads(line)["loss"]
        for line in (tmp_path / "run" / "loss.jsonl").read_text().splitlines()
    ]
    assert len(losses) == 30 and all(math.isfinite(v) for v in losses)
    card = json.loads((tmp_path / "run" / "model" / "config.json").read_text())
    assert card["trained"]["steps"] == 30 and card["trained"]["data_manifest"]["split"] == "train"
    # Resuming a finished run goes on from its checkpoint (here: nothing left to do).
    again = train_warp(train, tmp_path / "run", cfg, progress=lambda s: None)
    assert again["steps"] == 30
    fs = FORESIGHTS.create("warp", model_dir=str(tmp_path / "run" / "model"))
    sub = asyncio.run(fs.imagine(Observation(_frame(64)), "cross the door"))
    assert sub.rgb.shape == (64, 64, 3)
    asyncio.run(fs.close())
    # A training run refuses a held-out set, and a folder of another kind.
    with pytest.raises(ValueError, match="seeds < 1,000,000"):
        train_warp(val, tmp_path / "run2", cfg, progress=lambda s: None)


def test_arrive_wall_m_arrives_when_the_predicted_wall_is_near(tmp_path: Path) -> None:
    model = _tiny_model(tmp_path / "m")  # its wall distance is about 2.5 m (target_mean)
    frame = _frame()

    async def imagine(**kw: object) -> Any:
        fs = FORESIGHTS.create("warp", model_dir=str(model), arrive_m=0.0, **kw)
        await fs.load()  # type: ignore[attr-defined]
        sub = await fs.imagine(Observation(frame), "cross the door")
        await fs.close()
        return sub

    near = asyncio.run(imagine(arrive_wall_m=50.0))
    assert near.info["arrived"] and np.array_equal(near.rgb, frame.rgb)
    far = asyncio.run(imagine(arrive_wall_m=0.01))
    assert not far.info["arrived"]
    for bad in (0.0, -1.0, math.nan):
        with pytest.raises(ForesightError, match="arrive_wall_m"):
            FORESIGHTS.create("warp", model_dir=str(model), arrive_wall_m=bad)
