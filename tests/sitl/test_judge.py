"""The door-task referee, driven by straight flights checked with the real collision probe."""

from __future__ import annotations

import json

import numpy as np
import pybullet as pb
import pytest

from sitl.judge import EpisodeResult, Judge, Outcome
from sitl.world import VEHICLE_HEIGHT_M, VEHICLE_RADIUS_M, World, build_world

LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def door():
    cid = pb.connect(pb.DIRECT)
    yield build_world("door-easy", 2, cid)
    pb.disconnect(physicsClientId=cid)


def fly(
    world: World,
    judge: Judge,
    a: np.ndarray,
    b: np.ndarray,
    step_m: float = 0.05,
    dt_s: float = 0.1,
):
    """Straight from a to b in small steps, as the simulator would report them."""
    n = int(np.ceil(np.linalg.norm(b - a) / step_m))
    prev = a
    result = None
    for k in range(1, n + 1):
        p = a + (b - a) * k / n
        result = judge.update(k * dt_s, prev, p, world.vehicle_collision(p, LEVEL))
        if result is not None:
            break
        prev = p
    return result


def _door(world: World):
    assert world.door is not None
    return world.door


def test_straight_through_the_middle_is_crossed(door):
    c = _door(door).center_ned_m
    judge = Judge(door)
    result = fly(door, judge, np.array([0.0, 0.0, -1.0]), np.array([c[0] + 1.0, c[1], -1.0]))
    assert result is not None and result.outcome is Outcome.CROSSED and result.success
    assert result.p_ned_m[0] == pytest.approx(c[0])  # where it passed the plane
    assert result.p_ned_m[1] == pytest.approx(c[1], abs=0.05)
    # Latched: later updates, even a collision, return the same result.
    again = judge.update(99.0, np.zeros(3), np.zeros(3), "wall")
    assert again is result and judge.result is result


def test_into_the_wall_is_a_collision(door):
    d = _door(door)
    c = d.center_ned_m
    beside = c[1] + d.width_m / 2 + 0.5
    judge = Judge(door)
    result = fly(door, judge, np.array([0.0, beside, -1.0]), np.array([c[0] + 1.0, beside, -1.0]))
    assert result is not None and result.outcome is Outcome.COLLISION
    assert "wall" in result.detail
    assert result.p_ned_m[0] < c[0] - d.wall_thickness_m / 2  # stopped before the plane


def test_grazing_the_jamb_is_a_collision_with_the_frame(door):
    d = _door(door)
    c = d.center_ned_m
    y = c[1] - d.width_m / 2 + VEHICLE_RADIUS_M - 0.03
    result = fly(door, Judge(door), np.array([0.0, y, -1.0]), np.array([c[0] + 1.0, y, -1.0]))
    assert (
        result is not None and result.outcome is Outcome.COLLISION and "door_frame" in result.detail
    )


def test_judge_opening_agrees_with_the_collision_cylinder(door):
    """Just inside the shrunk opening: no contact and crossed; just outside: contact."""
    d = _door(door)
    c = d.center_ned_m
    edge_y = c[1] + d.width_m / 2 - VEHICLE_RADIUS_M
    top_z = c[2] - d.height_m / 2 + VEHICLE_HEIGHT_M / 2
    for p_in, p_out in (
        (np.array([c[0], edge_y - 0.005, -1.0]), np.array([c[0], edge_y + 0.005, -1.0])),
        (np.array([c[0], c[1], top_z + 0.005]), np.array([c[0], c[1], top_z - 0.005])),
    ):
        assert door.vehicle_collision(p_in, LEVEL) is None
        assert door.vehicle_collision(p_out, LEVEL) is not None
        result = Judge(door).update(1.0, p_in - [0.02, 0, 0], p_in + [0.02, 0, 0], None)
        assert result is not None and result.outcome is Outcome.CROSSED
        result = Judge(door).update(1.0, p_out - [0.02, 0, 0], p_out + [0.02, 0, 0], None)
        assert result is not None and result.outcome is Outcome.COLLISION


def test_tunnelling_through_the_wall_is_still_a_collision(door):
    c = _door(door).center_ned_m
    result = Judge(door).update(
        0.1, np.array([c[0] - 1, c[1] + 1.5, -1]), np.array([c[0] + 1, c[1] + 1.5, -1]), None
    )
    assert (
        result is not None
        and result.outcome is Outcome.COLLISION
        and "outside the opening" in result.detail
    )


def test_backwards_through_the_door_is_not_a_crossing(door):
    c = _door(door).center_ned_m
    judge = Judge(door)
    assert (
        judge.update(0.1, np.array([c[0] + 0.1, c[1], -1]), np.array([c[0] - 0.1, c[1], -1]), None)
        is None
    )
    assert judge.result is None


def test_collision_reported_on_the_crossing_step_wins(door):
    c = _door(door).center_ned_m
    result = Judge(door).update(0.1, c - [0.05, 0, 0], c + [0.05, 0, 0], "door_frame")
    assert result is not None and result.outcome is Outcome.COLLISION


def test_out_of_bounds_and_non_finite(door):
    lo, hi = door.bounds_min_ned_m, door.bounds_max_ned_m
    result = Judge(door).update(0.1, np.zeros(3), np.array([0.0, 0.0, lo[2] - 0.1]), None)
    assert result is not None and result.outcome is Outcome.OUT_OF_BOUNDS
    result = Judge(door).update(0.1, np.zeros(3), np.array([0.0, hi[1] + 1, -1.0]), None)
    assert result is not None and result.outcome is Outcome.OUT_OF_BOUNDS
    result = Judge(door).update(0.1, np.zeros(3), np.array([np.nan, 0.0, -1.0]), None)
    assert (
        result is not None
        and result.outcome is Outcome.OUT_OF_BOUNDS
        and "non-finite" in result.detail
    )


def test_timeout_counts_from_start(door):
    judge = Judge(door, timeout_s=5.0, start_s=100.0)
    p = np.array([0.0, 0.0, -1.0])
    assert judge.update(104.9, p, p, None) is None
    result = judge.update(105.0, p, p, None)
    assert result is not None and result.outcome is Outcome.TIMEOUT and result.t_s == 105.0


def test_write_records_the_result_as_json(door, tmp_path):
    judge = Judge(door)
    judge.write(tmp_path / "running.json")
    assert json.loads((tmp_path / "running.json").read_text())["outcome"] == "running"
    c = _door(door).center_ned_m
    fly(door, judge, np.array([0.0, 0.0, -1.0]), np.array([c[0] + 0.5, c[1], -1.0]))
    judge.write(tmp_path / "out" / "result.json")
    record = json.loads((tmp_path / "out" / "result.json").read_text())
    assert record["outcome"] == "crossed" and record["success"] is True
    assert (
        record["world"]["seed"] == 2 and record["world"]["door"]["width_m"] == _door(door).width_m
    )
    assert EpisodeResult.from_json(record) == judge.result


def test_a_record_without_a_verdict_says_where_the_vehicle_is(door):
    """Issue 18, case 2: a mission that lands short of the door is not "running" with no
    detail; its record says how far short and how far aside."""
    c = _door(door).center_ned_m
    n, lat = _door(door).normal_ned, _door(door).lateral_ned
    judge = Judge(door)
    p = c - 2.2 * n + 0.3 * lat + np.array([0.0, 0.0, 0.5])  # 0.5 m below the centre (NED)
    assert judge.update(1.0, p, p, None) is None
    rec = judge.to_json()
    assert rec["outcome"] == "running"
    assert rec["detail"].startswith("not crossed: 2.20 m short of the door plane, 0.30 m right of")
    assert "0.50 m below the door's centre" in rec["detail"]
