"""The ``door`` world: a door of the paper's difficulty, seen from a random start pose.

The paper randomises "initial poses, lighting, wall textures, and floors in each video",
and its Cam-Axis baseline "heads toward the goal but ultimately collides with the front
wall". So, unlike ``door-easy`` (the vehicle at the origin looking straight at a door
2-4 m ahead), everything here is drawn from the seed (``np.random.default_rng([seed,
3])``), in this order:

1. **The door.** The wall's mid-plane is ``distance_m`` (2-5 m) north of the spawn; the
   opening's centre is up to ``LATERAL_M`` (1.5 m) east or west of the spawn. Single
   (0.8-1.1 m wide) or double (1.2-1.6 m) doors, 2.0-2.3 m high, in walls 0.10-0.30 m
   thick; a frame whose profile (width 4-12 cm, standing 0.5-4 cm proud of the wall)
   varies; a threshold for half the doors.
2. **The leaves.** None, or one (two for a double door) hinged on the jambs, swung open
   into the far room (90-115 deg) or into the near room (95-120 deg, only where it keeps
   clear of the approach); flat, panelled or glazed (an open pane the far room shows
   through); a handle on each face.
3. **The start heading.** The vehicle spawns at the origin (home) with yaw = the bearing
   of the door centre + an offset of up to ``YAW_OFFSET_DEG`` (40 deg), drawn again until
   at least ``MIN_VISIBLE_FRAC`` of the door frame's angular width lies inside the
   camera's horizontal field of view (60 deg) less ``FOV_MARGIN_DEG``: always some
   overlap, as the paper's premise needs, but a flight straight along the camera axis
   mostly meets the wall.
4. **The rooms.** The near room reaches 0.8-2.0 m behind the spawn and 1.0-2.0 m beyond
   whichever of the spawn and the door frame is further out on each side; the far room is
   3-5 m deep; ceilings 2.6-3.0 m (at least 0.35 m above the door).
5. **A second opening** for 40% of the seeds: a window in the same wall, 0.3 m or more
   from the door frame, so that "the door" has to be recognised, not just "a hole".
6. **Furniture** (2-4 pieces in the near room, 1-3 in the far room) clear of the expert
   path: the oracle's curve from the spawn camera to 1 m in front of the door, then
   straight through (``_expert_polyline``), 0.75 m either side before the wall and
   0.85 m after.
7. **Textures and the light**, as in ``door-easy``.

``World.meta["start"]`` records the draw (distance, lateral offset, bearing, heading
offset, visible fraction); ``meta["door"]`` the door's kind, frame, leaves, threshold and
window. Bodies are created front to back as seen from the spawn (TinyRenderer draws in
creation order and rejects hidden pixels before shading them), so a frame costs about what
it costs in ``door-easy`` (``benchmarks/sitl_rtf.py --world``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from i2s_flight.frames import R_ENU_NED
from sitl import textures
from sitl.rooms import _Aabb, _add_furniture, _far_shell, _near_shell, _place_furniture, _Rooms
from sitl.scene import VEHICLE_RADIUS_M, Door, World
from sitl.scene_builder import _random_light, _reset, _SceneBuilder
from sitl.world import WORLDS

DISTANCE_M = (2.0, 5.0)  # spawn -> the wall's mid-plane
LATERAL_M = 1.5  # the door centre's offset from the spawn, either side
YAW_OFFSET_DEG = 40.0  # the start heading's offset from the door's bearing, either side
HFOV_DEG = 60.0  # the mission camera's (square image, 60 deg vertical field of view)
FOV_MARGIN_DEG = 2.0  # the visible part must lie this far inside the image edge
MIN_VISIBLE_FRAC = 0.25  # of the door frame's angular width, inside the field of view
CAMERA_FORWARD_M = 0.1  # the mission camera's offset ahead of the body centre
STANDOFF_M = 1.0  # the oracle's default end: this far in front of the door
_HEADING_TRIES = 200
_LEAF_CLEAR_M = VEHICLE_RADIUS_M + 0.25  # a near-room leaf keeps this far from the path


@dataclass(frozen=True)
class StartDraw:
    """Step 3: the spawn's heading and how much of the door it sees."""

    yaw_rad: float
    bearing_rad: float
    offset_rad: float
    visible_frac: float

    def to_json(self) -> dict[str, float]:
        return {
            "yaw_deg": math.degrees(self.yaw_rad),
            "bearing_deg": math.degrees(self.bearing_rad),
            "heading_offset_deg": math.degrees(self.offset_rad),
            "visible_frac": self.visible_frac,
        }


def visible_fraction(
    yaw_rad: float, p_cam_xy: np.ndarray, edges_xy: tuple[np.ndarray, np.ndarray]
) -> float:
    """The share of the angular interval between the two frame edges (points in the wall's
    near face, NED x/y) that lies inside the horizontal field of view less the margin."""
    a = [math.atan2(e[1] - p_cam_xy[1], e[0] - p_cam_xy[0]) for e in edges_xy]
    lo, hi = min(a) - yaw_rad, max(a) - yaw_rad
    half = math.radians(HFOV_DEG / 2.0 - FOV_MARGIN_DEG)
    inside = max(0.0, min(hi, half) - max(lo, -half))
    return inside / max(hi - lo, 1e-9)


def draw_heading(
    rng: np.random.Generator, door_xy: np.ndarray, edges_xy: tuple[np.ndarray, np.ndarray]
) -> StartDraw:
    """Step 3 of the module docstring: the offset is drawn again until enough of the door
    frame is in view (the camera sits ``CAMERA_FORWARD_M`` ahead of the spawn)."""
    bearing = math.atan2(float(door_xy[1]), float(door_xy[0]))
    limit = math.radians(YAW_OFFSET_DEG)
    for _ in range(_HEADING_TRIES):
        offset = float(rng.uniform(-limit, limit))
        yaw = bearing + offset
        p_cam = CAMERA_FORWARD_M * np.array([math.cos(yaw), math.sin(yaw)])
        frac = visible_fraction(yaw, p_cam, edges_xy)
        if frac >= MIN_VISIBLE_FRAC:
            return StartDraw(yaw, bearing, offset, frac)
    # Not reached for the drawn geometry (the door's centre alone is visible within
    # +-28 deg); kept so that a change of the constants fails loudly, not silently.
    raise RuntimeError(f"door world: no start heading sees the door in {_HEADING_TRIES} tries")


def _expert_polyline(p_cam_xy: np.ndarray, wall_x: float, lateral: float, far_x: float):
    """The oracle's path in plan view (``oracle.expert_path``'s quadratic Bezier from the
    camera to ``STANDOFF_M`` in front of the door, arriving along the normal), then
    straight on to the far wall: the corridor that furniture keeps clear of."""
    p_end = np.array([wall_x - STANDOFF_M, lateral])
    approach = max(0.0, float(p_end[0] - p_cam_xy[0]))
    ctrl = p_end - np.array([0.5 * approach, 0.0])
    u = np.linspace(0.0, 1.0, 41)[:, None]
    curve = (1 - u) ** 2 * p_cam_xy + 2 * (1 - u) * u * ctrl + u**2 * p_end
    beyond = np.stack([np.linspace(p_end[0], far_x, 25), np.full(25, lateral)], axis=1)
    return np.concatenate([curve, beyond[1:]])


def _box_point_distance(lo: np.ndarray, hi: np.ndarray, pts: np.ndarray) -> np.ndarray:
    d = np.maximum(np.maximum(lo[None, :2] - pts, pts - hi[None, :2]), 0.0)
    return np.hypot(d[:, 0], d[:, 1])


def _corridor_check(path_xy: np.ndarray, wall_x: float):
    """``clear(lo, hi)`` for :func:`sitl.rooms._place_furniture`: the box keeps 0.75 m from
    the path before the wall, 0.85 m after, and 0.9 m from the spawn."""
    clearance = np.where(path_xy[:, 0] < wall_x, 0.75, 0.85)

    def clear(lo: np.ndarray, hi: np.ndarray) -> bool:
        if np.any(_box_point_distance(lo, hi, path_xy) <= clearance):
            return False
        return float(_box_point_distance(lo, hi, np.zeros((1, 2)))[0]) > 0.9

    return clear


def _segment_path_distance(a: np.ndarray, b: np.ndarray, pts: np.ndarray) -> float:
    ab = b - a
    t = np.clip(((pts - a) @ ab) / max(float(ab @ ab), 1e-12), 0.0, 1.0)
    return float(np.min(np.linalg.norm(pts - (a + t[:, None] * ab), axis=1)))


def _wall_openings(
    b: _SceneBuilder,
    x: tuple[float, float],
    y: tuple[float, float],
    ceiling: float,
    cuts: list[tuple[float, float, float, float]],
    tex: int,
    tile: float,
) -> None:
    """A wall between ``y[0]`` and ``y[1]`` with rectangular holes ``(y0, y1, z_lo, z_hi)``
    (heights above the floor): full-height strips between the holes, a box below and one
    above each."""
    cuts = sorted(cuts)
    edge = y[0]
    for y0, y1, z_lo, z_hi in cuts:
        if y0 > edge:
            b.box("wall", (x[0], edge, 0.0), (x[1], y0, -ceiling), tex, tile)
        if z_lo > 0.0:
            b.box("wall", (x[0], y0, 0.0), (x[1], y1, -z_lo), tex, tile)
        b.box("wall", (x[0], y0, -z_hi), (x[1], y1, -ceiling), tex, tile)
        edge = y1
    if y[1] > edge:
        b.box("wall", (x[0], edge, 0.0), (x[1], y[1], -ceiling), tex, tile)


def _leaf_pieces(
    style: str, hinge: np.ndarray, direction: np.ndarray, lw: float, lt: float, lh: float
) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """(name, centre NED, local half extents) of one leaf: local x from the hinge to the
    free edge, local y across the leaf, local z up. Glazed leaves leave the pane open."""
    normal = np.array([-direction[1], direction[0], 0.0])
    up = np.array([0.0, 0.0, -1.0])
    base = hinge + np.array([0.0, 0.0, -0.005])

    def piece(name: str, along: float, height: float, across: float, half: tuple) -> tuple:
        c = base + direction * along + up * height + normal * across
        return (name, c, np.array(half, dtype=np.float64))

    pieces: list[tuple[str, np.ndarray, np.ndarray]] = []
    if style == "glazed":
        stile, rail, sill = 0.10, 0.10, 0.45 * lh
        pieces.append(piece("door_leaf", lw / 2, sill / 2, 0.0, (lw / 2, lt / 2, sill / 2)))
        top = lh - rail
        mid_h = (top - sill) / 2
        for along in (stile / 2, lw - stile / 2):
            pieces.append(piece("door_leaf", along, sill + mid_h, 0.0, (stile / 2, lt / 2, mid_h)))
        pieces.append(piece("door_leaf", lw / 2, lh - rail / 2, 0.0, (lw / 2, lt / 2, rail / 2)))
    else:
        pieces.append(piece("door_leaf", lw / 2, lh / 2, 0.0, (lw / 2, lt / 2, lh / 2)))
        if style == "panelled":
            for side in (-1.0, 1.0):
                for frac in (0.27, 0.7):
                    pieces.append(
                        piece(
                            "door_leaf",
                            lw / 2,
                            frac * lh,
                            side * (lt / 2 + 0.006),
                            (lw / 2 - 0.09, 0.006, 0.17 * lh),
                        )
                    )
    for side in (-1.0, 1.0):  # a lever handle on each face, 1 m up, near the free edge
        pieces.append(
            piece("door_handle", lw - 0.12, 1.0, side * (lt / 2 + 0.03), (0.07, 0.02, 0.015))
        )
    return pieces


def _draw_leaves(
    rng: np.random.Generator,
    double: bool,
    w: float,
    h: float,
    lateral: float,
    fx: tuple[float, float],
    path_xy: np.ndarray,
) -> list[dict[str, Any]]:
    """Step 2: the leaves' hinges, swing (room and angle) and style."""
    r = rng.uniform()
    if r < 0.2:
        return []
    room = "far" if r < 0.75 else "near"
    style = str(rng.choice(["flat", "panelled", "glazed"]))
    sides = (-1.0, 1.0) if double else (float(rng.choice([-1.0, 1.0])),)
    lt = 0.04
    lw = (w / 2.0 if double else w) - 0.01
    leaves = []
    for side in sides:
        hinge_y = lateral + side * (w / 2.0 + lt / 2.0)
        closed = np.array([0.0, -side, 0.0])
        leaf_room = room
        if leaf_room == "near":
            angle = math.radians(rng.uniform(95.0, 120.0))
            hinge = np.array([fx[0] - 0.005, hinge_y, 0.0])
            direction = math.cos(angle) * closed - math.sin(angle) * np.array([1.0, 0.0, 0.0])
            tip = hinge + direction * lw
            if _segment_path_distance(hinge[:2], tip[:2], path_xy) < _LEAF_CLEAR_M + lt:
                leaf_room = "far"  # it would stand in the approach: open it the other way
        if leaf_room == "far":
            angle = math.radians(rng.uniform(90.0, 115.0))
            hinge = np.array([fx[1] + 0.005, hinge_y, 0.0])
            direction = math.cos(angle) * closed + math.sin(angle) * np.array([1.0, 0.0, 0.0])
        d_enu = R_ENU_NED @ direction
        leaves.append(
            {
                "side": "east" if side > 0 else "west",
                "room": leaf_room,
                "open_deg": math.degrees(angle),
                "style": style,
                "width_m": lw,
                "hinge_ned": hinge,
                "direction_ned": direction,
                "yaw_enu": math.atan2(d_enu[1], d_enu[0]),
                "height_m": h - 0.015,
                "thickness_m": lt,
            }
        )
    return leaves


@WORLDS.register("door")
def build_door(seed: int, client_id: int) -> World:
    """Steps 1-7 of the module docstring."""
    rng = np.random.default_rng([seed, 3])
    _reset(client_id)
    b = _SceneBuilder(client_id, seed)

    # 1. The door (NED: x north, y east, z down; floor at z = 0, the spawn at the origin).
    wall_x = float(rng.uniform(*DISTANCE_M))
    lateral = float(rng.uniform(-LATERAL_M, LATERAL_M))
    double = bool(rng.uniform() < 0.25)
    w = float(rng.uniform(1.2, 1.6) if double else rng.uniform(0.8, 1.1))
    h = float(rng.uniform(2.0, 2.3))
    t = float(rng.uniform(0.10, 0.30))
    jamb = float(rng.uniform(0.04, 0.12))
    proud = float(rng.uniform(0.005, 0.04))
    threshold_m = float(rng.uniform(0.01, 0.03)) if rng.uniform() < 0.5 else 0.0
    wx0, wx1 = wall_x - t / 2.0, wall_x + t / 2.0
    fx0, fx1 = wx0 - proud, wx1 + proud
    cut_y0, cut_y1 = lateral - w / 2.0 - jamb, lateral + w / 2.0 + jamb

    # 3. The start heading (drawn before the rooms: the rooms are built around it).
    edges = (np.array([fx0, cut_y0]), np.array([fx0, cut_y1]))
    start = draw_heading(rng, np.array([wall_x, lateral]), edges)
    p_cam = CAMERA_FORWARD_M * np.array([math.cos(start.yaw_rad), math.sin(start.yaw_rad)])

    # 4. The rooms.
    ceiling = float(rng.uniform(max(2.6, h + 0.35), 3.0))
    back_x = -float(rng.uniform(0.8, 2.0))
    far_x = wx1 + float(rng.uniform(3.0, 5.0))
    west_y = min(0.0, cut_y0) - float(rng.uniform(1.0, 2.0))
    east_y = max(0.0, cut_y1) + float(rng.uniform(1.0, 2.0))
    shell = 0.2
    path_xy = _expert_polyline(p_cam, wall_x, lateral, far_x)

    # 2. The leaves.
    leaves = _draw_leaves(rng, double, w, h, lateral, (fx0, fx1), path_xy)

    # 5. A window in the door wall, on the side with more room.
    window: dict[str, Any] | None = None
    if rng.uniform() < 0.4:
        ww, wh = float(rng.uniform(0.5, 0.9)), float(rng.uniform(0.5, 0.9))
        sill = float(rng.uniform(0.8, 1.1))
        west_room, east_room = cut_y0 - west_y, east_y - cut_y1
        frame_w = 0.04
        need = ww + 2 * frame_w
        if max(west_room, east_room) >= need + 0.5 and sill + wh <= ceiling - 0.25:
            if east_room >= west_room:
                lo, hi = cut_y1 + 0.3, east_y - 0.2 - need
            else:
                lo, hi = west_y + 0.2, cut_y0 - 0.3 - need
            y0 = float(rng.uniform(lo, hi))
            window = {
                "y_ned_m": [y0, y0 + need],
                "sill_m": sill,
                "height_m": wh,
                "frame_m": frame_w,
                "mullion": bool(rng.uniform() < 0.5),
            }

    # 7. Textures.
    near_wall = b.texture("near_walls", str(rng.choice(textures.WALL_STYLES)), 0)
    door_wall = b.texture("door_wall", str(rng.choice(textures.WALL_STYLES)), 1)
    far_wall = b.texture("far_walls", str(rng.choice(textures.WALL_STYLES)), 2)
    floor_tex = b.texture("floor", str(rng.choice(textures.FLOOR_STYLES)), 3)
    ceil_tex = b.texture("ceiling", "plaster", 4)
    frame_tex = b.texture("door_frame", str(rng.choice(["wood", "painted"])), 5)
    leaf_tex = b.texture("door_leaf", str(rng.choice(["painted", "wood"])), 6)
    furn_tex = [
        b.texture(f"furniture_{k}", s, 7 + k) for k, s in enumerate(("fabric", "wood", "painted"))
    ]
    handle_tex = b.texture("door_handle", "painted", 10)
    wall_tile = float(rng.uniform(1.2, 2.0))
    floor_tile = float(rng.uniform(1.0, 2.0))

    # 6. Furniture, clear of the expert path, the leaves and the window's wall.
    occupied: list[_Aabb] = []
    for leaf in leaves:
        ends = np.stack(
            [leaf["hinge_ned"], leaf["hinge_ned"] + leaf["direction_ned"] * leaf["width_m"]]
        )
        occupied.append(_Aabb(ends.min(0) - 0.05, ends.max(0) + 0.05))
    clear = _corridor_check(path_xy, wall_x)
    rooms = {
        "near": ((back_x + 0.05, fx0 - 0.05), int(rng.integers(2, 5))),
        "far": ((fx1 + 0.1, far_x - 0.05), int(rng.integers(1, 4))),
    }
    furniture = {
        room: _place_furniture(rng, xr, n, (west_y, east_y), clear, occupied, len(furn_tex))
        for room, (xr, n) in rooms.items()
    }

    # Bodies, front to back as seen from the spawn.
    counters: dict[str, int] = {}
    for item in furniture["near"]:
        _add_furniture(b, item, furn_tex, counters)
    leaf_pieces = [
        (
            leaf,
            _leaf_pieces(
                leaf["style"],
                leaf["hinge_ned"],
                leaf["direction_ned"],
                leaf["width_m"],
                leaf["thickness_m"],
                leaf["height_m"],
            ),
        )
        for leaf in leaves
    ]
    for leaf, pieces in leaf_pieces:
        if leaf["room"] == "near":
            for name, c, half in pieces:
                tex = handle_tex if name == "door_handle" else leaf_tex
                b.oriented_box(name, c, half, leaf["yaw_enu"], tex, 1.0)
    b.box("door_frame", (fx0, cut_y0, 0.0), (fx1, lateral - w / 2.0, -(h + jamb)), frame_tex, 1.0)
    b.box("door_frame", (fx0, lateral + w / 2.0, 0.0), (fx1, cut_y1, -(h + jamb)), frame_tex, 1.0)
    b.box(
        "door_frame",
        (fx0, lateral - w / 2.0, -h),
        (fx1, lateral + w / 2.0, -(h + jamb)),
        frame_tex,
        1.0,
    )
    if threshold_m > 0:
        b.box(
            "threshold",
            (fx0, lateral - w / 2.0, 0.0),
            (fx1, lateral + w / 2.0, -threshold_m),
            frame_tex,
            1.0,
        )
    cuts = [(cut_y0, cut_y1, 0.0, h + jamb)]
    if window is not None:
        y0, y1 = window["y_ned_m"]
        sill, wh, f = window["sill_m"], window["height_m"], window["frame_m"]
        cuts.append((y0, y1, sill, sill + wh))
        bars = [
            ((fx0, y0, -sill), (fx1, y0 + f, -(sill + wh))),
            ((fx0, y1 - f, -sill), (fx1, y1, -(sill + wh))),
            ((fx0, y0, -sill), (fx1, y1, -(sill + f))),
            ((fx0, y0, -(sill + wh - f)), (fx1, y1, -(sill + wh))),
        ]
        if window["mullion"]:
            ym = (y0 + y1) / 2.0
            bars.append(((fx0, ym - f / 2, -sill), (fx1, ym + f / 2, -(sill + wh))))
        for lo_ned, hi_ned in bars:
            b.box("window_frame", lo_ned, hi_ned, frame_tex, 1.0)
    _wall_openings(b, (wx0, wx1), (west_y, east_y), ceiling, cuts, door_wall, wall_tile)
    shells = _Rooms(
        back_x, wall_x, far_x, west_y, east_y, ceiling,
        near_wall, far_wall, floor_tex, ceil_tex, wall_tile, floor_tile, shell,
    )  # fmt: skip
    _near_shell(b, shells)
    for leaf, pieces in leaf_pieces:
        if leaf["room"] == "far":
            for name, c, half in pieces:
                tex = handle_tex if name == "door_handle" else leaf_tex
                b.oriented_box(name, c, half, leaf["yaw_enu"], tex, 1.0)
    for item in furniture["far"]:
        _add_furniture(b, item, furn_tex, counters)
    _far_shell(b, shells)

    probe = b.probe()
    light = _random_light(rng)
    door = Door(
        center_ned_m=np.array([wall_x, lateral, -h / 2.0]),
        width_m=w,
        height_m=h,
        wall_thickness_m=t,
    )
    return World(
        name="door",
        seed=seed,
        client_id=client_id,
        door=door,
        spawn_p_ned_m=np.zeros(3),
        spawn_yaw_rad=start.yaw_rad,
        bounds_min_ned_m=np.array([back_x, west_y, -ceiling]),
        bounds_max_ned_m=np.array([far_x, east_y, 0.5]),
        body_names=b.body_names,
        light=light,
        probe_body_id=probe,
        floor_body_ids=frozenset(b.floor_ids),
        meta={
            "textures": b.styles,
            "ceiling_m": ceiling,
            "start": {"distance_m": wall_x, "lateral_m": lateral, **start.to_json()},
            "door": {
                "kind": "double" if double else "single",
                "jamb_m": jamb,
                "proud_m": proud,
                "threshold_m": threshold_m,
                "leaves": [
                    {k: v for k, v in leaf.items() if k not in ("hinge_ned", "direction_ned")}
                    | {"hinge_ned": leaf["hinge_ned"].tolist()}
                    for leaf in leaves
                ],
                "window": window,
            },
            "jamb_m": jamb,
            "leaf": None,
            "furniture": furniture,
        },
    )
