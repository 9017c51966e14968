"""Simulated scenes: PyBullet DIRECT worlds, textured procedurally, chosen by name.

The PyBullet world frame is ENU; everything public here is NED with home at the spawn
point, on the floor (``z_ned = 0`` is the floor, up is negative z). Every PyBullet call
names its ``physicsClientId`` so several worlds can live in one process.

Scenes
------
``plain``
    A large textured ground plane, nothing else.
``door``
    The paper-difficulty door (:mod:`sitl.door_world`): a random start heading and
    lateral offset, varied doors (single/double, leaves, handles, glazing, thresholds),
    sometimes a window beside it.
``door-easy``
    The earlier layout: the spawn faces north, and the room's north wall (2-4 m ahead)
    holds a door opening 0.8-1.2 m wide
    and 2.0-2.3 m high, its centre up to 0.4 m to either side, with a wooden frame and,
    for most seeds, an open door leaf; a second room beyond it; procedural wall, floor
    and ceiling textures; a few pieces of furniture clear of the straight path through
    the door; a random light (direction, colour, ambient) that the camera uses.

Everything random comes from ``seed``: the same seed gives the same scene and the same
images, bit for bit. :func:`build_world` resets the client first, and
:meth:`World.remove` resets it again, so one process may build many worlds in turn.

Where the parts are: the :class:`World` and the vehicle's size in :mod:`sitl.scene`, meshes in
:mod:`sitl.meshes`, the body builder and the random light in :mod:`sitl.scene_builder`, the
door scenes' rooms and furniture in :mod:`sitl.rooms`, the paper's door scene in
:mod:`sitl.door_world`; the registry, ``plain`` and ``door-easy`` here. This module
re-exports what callers import from it.
"""

from __future__ import annotations

import importlib
import math
from typing import Any

import numpy as np

from i2s_flight.frames import R_ENU_NED
from i2s_flight.registry import Registry
from sitl import textures
from sitl.meshes import Mesh, box_mesh, cylinder_mesh
from sitl.rooms import (
    _Aabb,
    _add_furniture,
    _far_shell,
    _near_shell,
    _path_clear,
    _place_furniture,
    _Rooms,
)
from sitl.scene import VEHICLE_HEIGHT_M, VEHICLE_RADIUS_M, Door, Lighting, World, ned_to_enu
from sitl.scene_builder import _random_light, _reset, _SceneBuilder

# Re-exported: callers import the scene types and meshes from here.
__all__ = [
    "VEHICLE_HEIGHT_M",
    "VEHICLE_RADIUS_M",
    "WORLDS",
    "Door",
    "Lighting",
    "Mesh",
    "World",
    "box_mesh",
    "build_door_easy",
    "build_plain",
    "build_world",
    "cylinder_mesh",
    "ned_to_enu",
    "world_names",
]


WORLDS: Registry[World] = Registry("world")


# Modules that register further scenes in WORLDS, imported on first use (they import
# this module's builders, so this module cannot import them at its top).
_SCENE_MODULES = ("sitl.door_world",)


def _load_scenes() -> None:
    for module in _SCENE_MODULES:
        importlib.import_module(module)


def world_names() -> list[str]:
    """The names :func:`build_world` knows."""
    _load_scenes()
    return list(WORLDS.names())


def build_world(name: str, seed: int, client_id: int) -> World:
    """Reset ``client_id`` and build the named scene on it; KeyError names the known ones."""
    _load_scenes()
    if int(seed) < 0:
        raise ValueError(f"build_world: seed must be >= 0, got {seed}")
    return WORLDS.create(name, seed=int(seed), client_id=int(client_id))


@WORLDS.register("plain")
def build_plain(seed: int, client_id: int) -> World:
    """A 100 m x 100 m textured ground plane; spawn at its centre facing north."""
    rng = np.random.default_rng([seed, 0])
    _reset(client_id)
    b = _SceneBuilder(client_id, seed)
    style = str(rng.choice(textures.FLOOR_STYLES + ("plaster",)))
    b.floor(
        (-50.0, -50.0), (50.0, 50.0), b.texture("floor", style), tile_m=float(rng.uniform(1.5, 3.0))
    )
    probe = b.probe()
    return World(
        name="plain",
        seed=seed,
        client_id=client_id,
        door=None,
        spawn_p_ned_m=np.zeros(3),
        spawn_yaw_rad=0.0,
        bounds_min_ned_m=np.array([-45.0, -45.0, -30.0]),
        bounds_max_ned_m=np.array([45.0, 45.0, 0.5]),
        body_names=b.body_names,
        light=_random_light(rng),
        probe_body_id=probe,
        floor_body_ids=frozenset(b.floor_ids),
        meta={"textures": b.styles},
    )


@WORLDS.register("door-easy")
def build_door_easy(seed: int, client_id: int) -> World:
    """Two rooms joined by a door in the wall 2-4 m north of the spawn, which faces it
    (the layout before the paper-difficulty ``door`` world; kept for regression tests
    and the comparison table).

    Steps: 1. draw the geometry; 2. textures; 3. lay out the door leaf and furniture;
    4. create the bodies (front to back); 5. the collision probe and the light.
    """
    rng = np.random.default_rng([seed, 1])
    _reset(client_id)
    b = _SceneBuilder(client_id, seed)

    # 1. Geometry (NED; x north, y east, z down; floor at z = 0).
    wall_x = float(rng.uniform(2.0, 4.0))
    t = float(rng.uniform(0.10, 0.20))
    offset = float(rng.uniform(-0.4, 0.4))
    w = float(rng.uniform(0.8, 1.2))
    h = float(rng.uniform(2.0, 2.3))
    ceiling = float(rng.uniform(max(2.6, h + 0.35), 3.0))
    back_x = -float(rng.uniform(1.5, 2.5))
    far_x = wall_x + t / 2.0 + float(rng.uniform(3.0, 5.0))
    west_y = -float(rng.uniform(2.0, 3.0))
    east_y = float(rng.uniform(2.0, 3.0))
    jamb = float(rng.uniform(0.05, 0.08))
    proud = 0.015  # frame stands out of the wall faces
    shell = 0.2  # outer wall thickness

    # 2. Textures.
    near_wall = b.texture("near_walls", str(rng.choice(textures.WALL_STYLES)), 0)
    door_wall = b.texture("door_wall", str(rng.choice(textures.WALL_STYLES)), 1)
    far_wall = b.texture("far_walls", str(rng.choice(textures.WALL_STYLES)), 2)
    floor_tex = b.texture("floor", str(rng.choice(textures.FLOOR_STYLES)), 3)
    ceil_tex = b.texture("ceiling", "plaster", 4)
    frame_tex = b.texture("door_frame", "wood", 5)
    leaf_tex = b.texture("door_leaf", str(rng.choice(["painted", "wood"])), 6)
    furn_tex = [
        b.texture(f"furniture_{k}", s, 7 + k) for k, s in enumerate(("fabric", "wood", "painted"))
    ]
    wall_tile = float(rng.uniform(1.2, 2.0))
    floor_tile = float(rng.uniform(1.0, 2.0))

    # 3. Lay out the door leaf and the furniture (NED boxes), clear of the straight path
    #    spawn -> door -> far room.
    wx0, wx1 = wall_x - t / 2.0, wall_x + t / 2.0
    fx0, fx1 = wx0 - proud, wx1 + proud
    cut_y0, cut_y1 = offset - w / 2.0 - jamb, offset + w / 2.0 + jamb
    occupied: list[_Aabb] = []
    leaf: dict[str, Any] | None = None
    if rng.uniform() < 0.7:
        side = float(rng.choice([-1.0, 1.0]))  # hinge on the west (-1) or east (+1) jamb
        angle = math.radians(rng.uniform(90.0, 115.0))  # swung into the far room
        leaf_t, leaf_w, leaf_h = 0.04, w - 0.01, h - 0.015
        hinge = np.array([fx1 + 0.005, offset + side * (w / 2.0 + leaf_t / 2.0), 0.0])
        closed_dir = np.array([0.0, -side, 0.0])
        direction = math.cos(angle) * closed_dir + math.sin(angle) * np.array([1.0, 0.0, 0.0])
        ends = np.stack([hinge, hinge + direction * leaf_w])
        occupied.append(_Aabb(ends.min(0) - 0.05, ends.max(0) + 0.05))
        d_enu = R_ENU_NED @ direction
        leaf = {
            "side": "east" if side > 0 else "west",
            "open_deg": math.degrees(angle),
            "center_ned": hinge
            + direction * leaf_w / 2.0
            + np.array([0.0, 0.0, -(leaf_h / 2.0 + 0.005)]),
            "half": np.array([leaf_w / 2.0, leaf_t / 2.0, leaf_h / 2.0]),
            "yaw_enu": math.atan2(d_enu[1], d_enu[0]),
        }
    rooms = {
        "near": ((back_x + 0.05, fx0 - 0.05), int(rng.integers(2, 5))),
        "far": ((fx1 + 0.1, far_x - 0.05), int(rng.integers(1, 4))),
    }
    furniture = {
        room: _place_furniture(
            rng,
            xr,
            n,
            (west_y, east_y),
            lambda lo, hi: _path_clear(lo, hi, wall_x, offset),
            occupied,
            len(furn_tex),
        )
        for room, (xr, n) in rooms.items()
    }

    # 4. Bodies, created front to back as seen from the spawn looking north: TinyRenderer
    #    draws in creation order and rejects hidden pixels before shading them.
    counters: dict[str, int] = {}
    for item in furniture["near"]:
        _add_furniture(b, item, furn_tex, counters)
    b.box("door_frame", (fx0, cut_y0, 0.0), (fx1, offset - w / 2.0, -(h + jamb)), frame_tex, 1.0)
    b.box("door_frame", (fx0, offset + w / 2.0, 0.0), (fx1, cut_y1, -(h + jamb)), frame_tex, 1.0)
    b.box(
        "door_frame",
        (fx0, offset - w / 2.0, -h),
        (fx1, offset + w / 2.0, -(h + jamb)),
        frame_tex,
        1.0,
    )
    b.box("wall", (wx0, west_y, 0.0), (wx1, cut_y0, -ceiling), door_wall, wall_tile)
    b.box("wall", (wx0, cut_y1, 0.0), (wx1, east_y, -ceiling), door_wall, wall_tile)
    b.box("wall", (wx0, cut_y0, -(h + jamb)), (wx1, cut_y1, -ceiling), door_wall, wall_tile)
    shells = _Rooms(
        back_x, wall_x, far_x, west_y, east_y, ceiling,
        near_wall, far_wall, floor_tex, ceil_tex, wall_tile, floor_tile, shell,
    )  # fmt: skip
    _near_shell(b, shells)
    if leaf is not None:
        b.oriented_box(
            "door_leaf",
            leaf.pop("center_ned"),
            leaf.pop("half"),
            leaf.pop("yaw_enu"),
            leaf_tex,
            1.0,
        )
    for item in furniture["far"]:
        _add_furniture(b, item, furn_tex, counters)
    _far_shell(b, shells)

    probe = b.probe()  # 5.
    light = _random_light(rng)
    door = Door(
        center_ned_m=np.array([wall_x, offset, -h / 2.0]), width_m=w, height_m=h, wall_thickness_m=t
    )
    return World(
        name="door-easy",
        seed=seed,
        client_id=client_id,
        door=door,
        spawn_p_ned_m=np.zeros(3),
        spawn_yaw_rad=0.0,
        bounds_min_ned_m=np.array([back_x, west_y, -ceiling]),
        bounds_max_ned_m=np.array([far_x, east_y, 0.5]),
        body_names=b.body_names,
        light=light,
        probe_body_id=probe,
        floor_body_ids=frozenset(b.floor_ids),
        meta={
            "textures": b.styles,
            "ceiling_m": ceiling,
            "jamb_m": jamb,
            "leaf": leaf,
            "furniture": furniture,
        },
    )
