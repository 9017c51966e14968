"""The paper-difficulty ``door`` world: the drawn start pose, the door's variety, the
oracle's path from the start, and the judge on it (real PyBullet, real renders)."""

from __future__ import annotations

import math

import numpy as np
import pybullet as pb
import pytest

from i2s_flight.foresight.oracle import DoorGeometry, camera_rotation, expert_path
from i2s_flight.frames import make_transform
from sitl.camera import CameraSpec, projection_matrix, view_matrix
from sitl.door_world import (
    DISTANCE_M,
    HFOV_DEG,
    LATERAL_M,
    MIN_VISIBLE_FRAC,
    YAW_OFFSET_DEG,
    visible_fraction,
)
from sitl.judge import Judge, Outcome
from sitl.world import VEHICLE_RADIUS_M, build_world, world_names

LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
SEEDS = range(1_000_000, 1_000_040)
TAKEOFF_M = 1.2


@pytest.fixture(scope="module")
def client():
    cid = pb.connect(pb.DIRECT)
    yield cid
    pb.disconnect(physicsClientId=cid)


@pytest.fixture(scope="module")
def scenes(client):
    """The JSON description of 40 held-out scenes (each built, then removed)."""
    out = {}
    for seed in SEEDS:
        w = build_world("door", seed, client)
        out[seed] = w.to_json()
        w.remove()
    return out


def _camera_start(world) -> np.ndarray:
    yaw = world.spawn_yaw_rad
    p = np.array([0.1 * math.cos(yaw), 0.1 * math.sin(yaw), -TAKEOFF_M])
    return make_transform(camera_rotation(yaw, 0.0), p)


def test_both_door_worlds_are_registered(client):
    assert {"door", "door-easy", "plain"} <= set(world_names())


def test_start_pose_is_drawn_within_the_spec_and_inside_the_room(scenes):
    for seed, w in scenes.items():
        start, door = w["meta"]["start"], w["door"]
        assert DISTANCE_M[0] <= start["distance_m"] <= DISTANCE_M[1], seed
        assert door["center_ned_m"][0] == pytest.approx(start["distance_m"])
        assert abs(start["lateral_m"]) <= LATERAL_M
        assert abs(start["heading_offset_deg"]) <= YAW_OFFSET_DEG
        assert math.radians(start["yaw_deg"]) == pytest.approx(w["spawn_yaw_rad"])
        assert w["spawn_p_ned_m"] == [0.0, 0.0, 0.0]  # home is the spawn
        lo, hi = np.array(w["bounds_min_ned_m"]), np.array(w["bounds_max_ned_m"])
        assert np.all(lo[:2] <= -0.8 + 1e-9) and hi[1] >= 1.0  # >= 0.8 m behind, 1 m aside


def test_start_pose_varies_and_is_seeded(client, scenes):
    offsets = [w["meta"]["start"]["heading_offset_deg"] for w in scenes.values()]
    laterals = [w["meta"]["start"]["lateral_m"] for w in scenes.values()]
    assert max(offsets) > 20 and min(offsets) < -20
    assert max(laterals) > 0.8 and min(laterals) < -0.8
    again = build_world("door", 1_000_003, client)
    assert again.to_json() == scenes[1_000_003]
    again.remove()


def test_some_of_the_door_frame_is_in_view_at_every_start(client):
    """Rendered with PyBullet's segmentation mask at the take-off pose: door-frame pixels
    are there in every scene (the paper's premise: some overlap with the goal)."""
    spec = CameraSpec(width=96, height=96)
    proj = tuple(projection_matrix(spec.intrinsics, spec.near_m, spec.far_m).T.reshape(-1))
    for seed in list(SEEDS)[:12]:
        w = build_world("door", seed, client)
        view = tuple(view_matrix(_camera_start(w)).T.reshape(-1))
        _, _, _, _, seg = pb.getCameraImage(
            96,
            96,
            viewMatrix=view,
            projectionMatrix=proj,
            renderer=pb.ER_TINY_RENDERER,
            physicsClientId=client,
        )
        seg = np.asarray(seg).reshape(96, 96) & ((1 << 24) - 1)
        frame_ids = set(w.bodies_named("door_frame"))
        share = float(np.isin(seg, list(frame_ids)).mean())
        assert share > 0.002, (seed, share, w.meta["start"])
        w.remove()


def test_visible_fraction_measures_the_overlap_with_the_field_of_view():
    edges = (np.array([3.0, -0.5]), np.array([3.0, 0.5]))
    assert visible_fraction(0.0, np.zeros(2), edges) == pytest.approx(1.0)
    half = math.radians(HFOV_DEG / 2)
    assert visible_fraction(half + 0.5, np.zeros(2), edges) == 0.0  # looking well aside
    partly = visible_fraction(half, np.zeros(2), edges)
    assert 0.3 < partly < 0.5  # the image edge runs through the door's middle
    assert MIN_VISIBLE_FRAC > 0


def test_flying_straight_along_the_camera_axis_mostly_misses(scenes):
    """Cam-Axis's premise: the straight line from the start passes the door plane inside
    the opening (shrunk by the vehicle radius) in a minority of scenes."""
    hits = 0
    for w in scenes.values():
        yaw, door = w["spawn_yaw_rad"], w["door"]
        x, y = door["center_ned_m"][:2]
        y_at = x * math.tan(yaw)
        hits += abs(y_at - y) < door["width_m"] / 2 - VEHICLE_RADIUS_M
    assert hits <= 0.35 * len(scenes), hits


def test_doors_vary_as_the_spec_says(scenes):
    doors = [w["meta"]["door"] for w in scenes.values()]
    assert {d["kind"] for d in doors} == {"single", "double"}
    leaves = [leaf for d in doors for leaf in d["leaves"]]
    assert {leaf["room"] for leaf in leaves} == {"near", "far"}
    assert {leaf["style"] for leaf in leaves} == {"flat", "panelled", "glazed"}
    assert any(not d["leaves"] for d in doors)
    assert any(d["window"] for d in doors) and any(not d["window"] for d in doors)
    assert any(d["threshold_m"] > 0 for d in doors)
    widths = [w["door"]["width_m"] for w in scenes.values()]
    assert min(widths) < 0.9 and max(widths) > 1.2
    thick = [w["door"]["wall_thickness_m"] for w in scenes.values()]
    assert min(thick) < 0.15 and max(thick) > 0.25


@pytest.mark.parametrize("seed", list(SEEDS)[:10])
def test_oracle_path_from_the_start_and_through_the_door_is_clear(client, seed):
    """The oracle's expert path from the take-off pose, then 2 m straight through (the
    forward skill), touches nothing: every drawn start can be flown."""
    w = build_world("door", seed, client)
    assert w.door is not None
    path = expert_path(_camera_start(w), DoorGeometry.from_json(w.door.to_json()), spacing_m=0.05)
    body_back = np.array([0.1, 0.0, 0.0])  # the camera is 0.1 m ahead of the body
    for T in path.waypoints:
        p = T[:3, 3] - T[:3, :3] @ np.array([0.0, 0.0, 0.1])
        assert w.vehicle_collision(p, LEVEL) is None, (seed, p)
        assert w.in_bounds(p)
    end = path.waypoints[-1][:3, 3] - body_back
    judge = Judge(w)
    prev = end
    result = None
    for s in np.linspace(0.05, 2.0, 40):
        p = end + np.array([s, 0.0, 0.0])
        result = judge.update(s, prev, p, w.vehicle_collision(p, LEVEL))
        if result is not None:
            break
        prev = p
    assert result is not None and result.outcome is Outcome.CROSSED, (seed, result)
    w.remove()


def test_the_window_is_not_the_door(client, scenes):
    """Flying through the second opening is judged as hitting the wall, not crossing."""
    seed = next(s for s, w in scenes.items() if w["meta"]["door"]["window"])
    w = build_world("door", seed, client)
    win = w.meta["door"]["window"]
    y0, y1 = win["y_ned_m"]
    y = y0 + 0.3 * (y1 - y0)  # a quarter in: clear of the frame and of a mullion
    z = -(win["sill_m"] + win["height_m"] / 2)
    assert w.door is not None
    x = w.door.center_ned_m[0]
    a, b = np.array([x - 0.5, y, z]), np.array([x + 0.5, y, z])
    hit = pb.rayTest(  # a real hole: a ray through it meets nothing (ENU = y, x, -z)
        [y, x - 0.5, -z], [y, x + 0.5, -z], physicsClientId=client
    )[0][0]
    assert hit == -1, w.body_names.get(hit)
    result = Judge(w).update(1.0, a, b, None)
    assert result is not None and result.outcome is Outcome.COLLISION
    assert "outside the opening" in result.detail
    w.remove()
