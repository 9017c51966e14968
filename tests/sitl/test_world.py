"""Scenes: registry, door geometry, collision probe, rebuild/remove (real PyBullet)."""

from __future__ import annotations

import time

import numpy as np
import pybullet as pb
import pytest

from i2s_flight.frames import euler_to_matrix, matrix_to_quat
from sitl.world import VEHICLE_HEIGHT_M, VEHICLE_RADIUS_M, WORLDS, build_world

LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def client():
    cid = pb.connect(pb.DIRECT)
    yield cid
    pb.disconnect(physicsClientId=cid)


@pytest.fixture(scope="module")
def door_world():
    cid = pb.connect(pb.DIRECT)  # its own client: other tests rebuild theirs
    yield build_world("door-easy", 4, cid)  # seed 4 has an open door leaf
    pb.disconnect(physicsClientId=cid)


def test_registry_knows_both_worlds_and_names_them_on_error(client):
    assert {"plain", "door-easy"} <= set(WORLDS.names())
    with pytest.raises(KeyError, match="door.*plain|plain.*door"):
        build_world("castle", 0, client)


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_door_geometry_stays_within_the_spec(client, seed):
    w = build_world("door-easy", seed, client)
    d = w.door
    assert d is not None
    assert 2.0 <= d.center_ned_m[0] <= 4.0
    assert abs(d.center_ned_m[1]) <= 0.4
    assert 0.8 <= d.width_m <= 1.2 and 2.0 <= d.height_m <= 2.3
    assert d.center_ned_m[2] == pytest.approx(-d.height_m / 2)
    np.testing.assert_allclose(d.normal_ned, [1, 0, 0])
    np.testing.assert_array_equal(w.spawn_p_ned_m, np.zeros(3))
    assert w.in_bounds(w.spawn_p_ned_m) and w.in_bounds(d.center_ned_m)
    assert w.bounds_max_ned_m[0] > d.center_ned_m[0] + 2.0  # a room beyond the door
    names = set(w.body_names.values())
    assert {"wall", "door_frame", "floor", "ceiling"} <= names
    assert any(n.split("_")[0] in ("table", "cabinet", "stool", "crate") for n in names)
    assert w.light.ambient > 0 and np.linalg.norm(w.light.direction_ned) == pytest.approx(1.0)
    assert w.light.direction_ned[2] < 0  # from above


def test_seeds_vary_the_scene(client):
    a, b = build_world("door-easy", 0, client), build_world("door-easy", 1, client)
    assert a.door is not None and b.door is not None
    assert a.door.center_ned_m[0] != b.door.center_ned_m[0]
    assert not np.allclose(a.light.direction_ned, b.light.direction_ned)


@pytest.mark.parametrize("seed", [0, 4])
def test_straight_path_through_the_door_is_free(client, seed):
    """Spawn -> door centre -> 1.5 m beyond, at 1 m height: nothing in the way."""
    w = build_world("door-easy", seed, client)
    assert w.door is not None
    c = w.door.center_ned_m
    start, door, beyond = (
        np.array([0, 0, -1.0]),
        np.array([c[0], c[1], -1.0]),
        np.array([c[0] + 1.5, c[1], -1.0]),
    )
    for a, b in ((start, door), (door, beyond)):
        for s in np.linspace(0, 1, 60):
            assert w.vehicle_collision(a + s * (b - a), LEVEL) is None


def test_vehicle_collision_names_wall_frame_and_nothing_in_the_opening(door_world):
    w = door_world
    assert w.door is not None
    c, half_w = w.door.center_ned_m, w.door.width_m / 2
    x = c[0]
    assert w.vehicle_collision(np.array([x, c[1] + half_w + 0.6, -1.0]), LEVEL) == "wall"
    assert w.vehicle_collision(np.array([x, c[1] - half_w + 0.12, -1.0]), LEVEL) == "door_frame"
    assert w.vehicle_collision(np.array([x, c[1], c[2]]), LEVEL) is None  # middle of the opening
    assert w.vehicle_collision(np.array([0.0, 0.0, -1.0]), LEVEL) is None  # free space
    assert w.vehicle_collision(np.array([0.0, 0.0, 0.0]), LEVEL) is None  # on the floor: ignored
    ceiling = w.meta["ceiling_m"]
    assert w.vehicle_collision(np.array([0.0, 0.0, -ceiling + 0.05]), LEVEL) == "ceiling"


def test_collision_boundary_matches_the_cylinder(door_world):
    """The cylinder touches the jamb exactly when its centre is within 0.15 m of the edge,
    and the head when within half the height; a tilt sweeps the rim further out."""
    w = door_world
    assert w.door is not None
    c, half_w, h = w.door.center_ned_m, w.door.width_m / 2, w.door.height_m
    edge = c[1] + half_w
    for margin, expect in ((0.01, None), (-0.01, "door_frame")):
        p = np.array([c[0], edge - VEHICLE_RADIUS_M - margin, -1.0])
        assert w.vehicle_collision(p, LEVEL) == expect
        p = np.array([c[0], c[1], -h + VEHICLE_HEIGHT_M / 2 + margin])
        assert w.vehicle_collision(p, LEVEL) == expect
    # Rolled 30 deg, the rim reaches r cos 30 + (h/2) sin 30 = 0.160 m sideways.
    p = np.array([c[0], edge - 0.155, -1.0])
    assert w.vehicle_collision(p, LEVEL) is None
    rolled = matrix_to_quat(euler_to_matrix(np.radians(30), 0.0, 0.0))
    assert w.vehicle_collision(p, rolled) == "door_frame"


def test_vehicle_collision_is_fast(door_world):
    w = door_world
    assert w.door is not None
    pts = [np.array([x, 0.1, -1.0]) for x in np.linspace(0.0, w.door.center_ned_m[0], 200)]
    w.vehicle_collision(pts[0], LEVEL)
    t0 = time.perf_counter()
    for p in pts:
        w.vehicle_collision(p, LEVEL)
    per_call = (time.perf_counter() - t0) / len(pts)
    assert per_call < 0.2e-3, f"{per_call * 1e6:.0f} us per call"


def test_door_leaf_is_an_obstacle_beside_the_path(door_world):
    w = door_world
    assert w.meta["leaf"] is not None and w.bodies_named("door_leaf")
    (leaf_id,) = w.bodies_named("door_leaf")
    lo, hi = pb.getAABB(leaf_id, physicsClientId=w.client_id)
    centre_enu = (np.array(lo) + np.array(hi)) / 2
    p_ned = np.array([centre_enu[1], centre_enu[0], -1.0])
    assert w.vehicle_collision(p_ned, LEVEL) == "door_leaf"


def test_plain_world_is_a_ground_plane(client):
    w = build_world("plain", 2, client)
    assert w.door is None and set(w.body_names.values()) == {"floor"}
    assert w.vehicle_collision(np.array([5.0, -3.0, -1.0]), LEVEL) is None
    assert w.in_bounds(np.array([10.0, 10.0, -5.0])) and not w.in_bounds(
        np.array([60.0, 0.0, -1.0])
    )


def test_worlds_rebuild_and_remove_cleanly(client):
    counts = set()
    for _ in range(3):
        w = build_world("door-easy", 7, client)
        counts.add(pb.getNumBodies(physicsClientId=client))
    assert len(counts) == 1  # no leftovers accumulate
    w.remove()
    assert pb.getNumBodies(physicsClientId=client) == 0


def test_world_json_is_serialisable(door_world):
    import json

    d = json.loads(json.dumps(door_world.to_json()))
    assert d["name"] == "door-easy" and d["door"]["width_m"] == door_world.door.width_m  # type: ignore[union-attr]
