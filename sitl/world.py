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
"""

from __future__ import annotations

import importlib
import math
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pybullet as pb

from i2s_flight.frames import R_ENU_NED, matrix_to_quat, quat_multiply
from i2s_flight.registry import Registry
from sitl import textures

VEHICLE_RADIUS_M = 0.15
VEHICLE_HEIGHT_M = 0.12
# Sphere around the vehicle cylinder, for the broad-phase query.
_VEHICLE_BOUND_M = math.hypot(VEHICLE_RADIUS_M, VEHICLE_HEIGHT_M / 2.0) + 0.02
# Texture coordinates stay positive (TinyRenderer wraps with modf, which keeps the sign).
_UV_OFFSET_M = 64.0
# Where the collision probe waits between queries (ENU), far below everything.
_PROBE_PARK_ENU = (0.0, 0.0, -1000.0)
_Q_ENU_NED = matrix_to_quat(R_ENU_NED)
_IDENTITY_XYZW = (0.0, 0.0, 0.0, 1.0)


def ned_to_enu(p_ned: np.ndarray) -> np.ndarray:
    return R_ENU_NED @ np.asarray(p_ned, dtype=np.float64).reshape(3)


def _xyzw(q_wxyz: np.ndarray) -> tuple[float, float, float, float]:
    return (float(q_wxyz[1]), float(q_wxyz[2]), float(q_wxyz[3]), float(q_wxyz[0]))


@dataclass(frozen=True)
class Door:
    """A door opening in a wall. ``center_ned_m``: centre of the clear opening (x is the
    wall's mid-plane, y the lateral centre, z = -height/2). The vehicle crosses it going
    along ``normal_ned``."""

    center_ned_m: np.ndarray
    width_m: float
    height_m: float
    wall_thickness_m: float
    normal_ned: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "center_ned_m", np.asarray(self.center_ned_m, dtype=np.float64).reshape(3)
        )
        n = np.asarray(self.normal_ned, dtype=np.float64).reshape(3)
        object.__setattr__(self, "normal_ned", n / np.linalg.norm(n))

    @property
    def lateral_ned(self) -> np.ndarray:
        """Unit vector along the opening's width (right of the crossing direction)."""
        lat = np.cross(np.array([0.0, 0.0, 1.0]), self.normal_ned)
        return lat / np.linalg.norm(lat)

    def to_json(self) -> dict[str, Any]:
        return {
            "center_ned_m": [float(v) for v in self.center_ned_m],
            "width_m": self.width_m,
            "height_m": self.height_m,
            "wall_thickness_m": self.wall_thickness_m,
            "normal_ned": [float(v) for v in self.normal_ned],
        }


@dataclass(frozen=True)
class Lighting:
    """The scene light for TinyRenderer. ``direction_ned`` points from the scene towards
    the light (so light from above has a negative z); coefficients weight the ambient,
    diffuse and specular terms."""

    direction_ned: np.ndarray
    color_rgb: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.6
    diffuse: float = 0.35
    specular: float = 0.05
    distance_m: float = 10.0

    @property
    def direction_enu(self) -> np.ndarray:
        return R_ENU_NED @ np.asarray(self.direction_ned, dtype=np.float64)

    def to_json(self) -> dict[str, Any]:
        return {
            "direction_ned": [float(v) for v in self.direction_ned],
            "color_rgb": list(self.color_rgb),
            "ambient": self.ambient,
            "diffuse": self.diffuse,
            "specular": self.specular,
        }


def _default_light() -> Lighting:
    d = np.array([0.3, 0.2, -1.0])
    return Lighting(direction_ned=d / np.linalg.norm(d))


@dataclass
class World:
    """A built scene on one PyBullet client. Public geometry is NED (home = spawn)."""

    name: str
    seed: int
    client_id: int
    door: Door | None
    spawn_p_ned_m: np.ndarray
    spawn_yaw_rad: float
    bounds_min_ned_m: np.ndarray
    bounds_max_ned_m: np.ndarray
    body_names: dict[int, str]
    light: Lighting = field(default_factory=_default_light)
    probe_body_id: int = -1
    floor_body_ids: frozenset[int] = frozenset()
    meta: dict[str, Any] = field(default_factory=dict)
    # Held around every PyBullet call on this client (renders come from other threads).
    lock: threading.RLock = field(default_factory=threading.RLock, repr=False, compare=False)

    def __post_init__(self) -> None:
        self._obstacles = frozenset(b for b in self.body_names if b not in self.floor_body_ids)

    def vehicle_collision(self, p_ned_m: np.ndarray, q_ned_frd: np.ndarray) -> str | None:
        """Name of what the vehicle's collision cylinder touches at this pose, else None.

        The cylinder (radius 0.15 m, height 0.12 m, axis along body z, centred on
        ``p_ned_m``) is moved there and tested with ``getClosestPoints`` (distance <= 0)
        against the scene's bodies found by a broad-phase box query; the floor is ignored.
        Touching several, it names the deepest contact.
        """
        p_enu = R_ENU_NED @ np.asarray(p_ned_m, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(p_enu)):
            raise ValueError(f"vehicle_collision: non-finite position p_ned_m={p_ned_m}")
        q = np.asarray(q_ned_frd, dtype=np.float64).reshape(4)
        q_enu = quat_multiply(_Q_ENU_NED, q / np.linalg.norm(q))
        lo = (p_enu - _VEHICLE_BOUND_M).tolist()
        hi = (p_enu + _VEHICLE_BOUND_M).tolist()
        cid = self.client_id
        with self.lock:
            pb.resetBasePositionAndOrientation(
                self.probe_body_id, p_enu.tolist(), _xyzw(q_enu), physicsClientId=cid
            )
            best: tuple[float, int] | None = None
            try:
                for body, _link in pb.getOverlappingObjects(lo, hi, physicsClientId=cid) or ():
                    if body not in self._obstacles:
                        continue
                    points = pb.getClosestPoints(self.probe_body_id, body, 0.0, physicsClientId=cid)
                    if points:
                        depth = min(pt[8] for pt in points)
                        if best is None or (depth, body) < best:
                            best = (depth, body)
            finally:
                pb.resetBasePositionAndOrientation(
                    self.probe_body_id, _PROBE_PARK_ENU, _IDENTITY_XYZW, physicsClientId=cid
                )
        return None if best is None else self.body_names[best[1]]

    def in_bounds(self, p_ned_m: np.ndarray) -> bool:
        p = np.asarray(p_ned_m, dtype=np.float64).reshape(3)
        return bool(
            np.all(np.isfinite(p))
            and np.all(p >= self.bounds_min_ned_m)
            and np.all(p <= self.bounds_max_ned_m)
        )

    def bodies_named(self, name: str) -> list[int]:
        """PyBullet ids of the bodies called exactly ``name`` (a wall has several)."""
        return sorted(b for b, n in self.body_names.items() if n == name)

    def remove(self) -> None:
        """Remove everything from this world's client (``resetSimulation``)."""
        with self.lock:
            pb.resetSimulation(physicsClientId=self.client_id)
            self.body_names = {}
            self._obstacles = frozenset()

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "seed": self.seed,
            "door": None if self.door is None else self.door.to_json(),
            "spawn_p_ned_m": [float(v) for v in self.spawn_p_ned_m],
            "spawn_yaw_rad": self.spawn_yaw_rad,
            "bounds_min_ned_m": [float(v) for v in self.bounds_min_ned_m],
            "bounds_max_ned_m": [float(v) for v in self.bounds_max_ned_m],
            "light": self.light.to_json(),
            "meta": self.meta,
        }


# ---------------------------------------------------------------------------- meshes

Mesh = tuple[list[list[float]], list[int], list[list[float]], list[list[float]]]


def box_mesh(half_enu: np.ndarray, uv_origin_enu: np.ndarray, tile_m: float) -> Mesh:
    """Six outward-facing quads (counter-clockwise seen from outside: TinyRenderer culls
    back faces). Texture coordinates are world metres / tile_m, so neighbouring boxes
    continue each other's texture; vertical faces keep the texture upright."""
    verts: list[list[float]] = []
    idx: list[int] = []
    uvs: list[list[float]] = []
    nrm: list[list[float]] = []
    e = np.eye(3)
    for a in range(3):
        for s in (-1.0, 1.0):
            n = s * e[a]
            if a == 2:
                t1, t2 = e[0], s * e[1]
            elif a == 0:
                t1, t2 = s * e[1], e[2]
            else:
                t1, t2 = -s * e[0], e[2]
            h1 = float(np.abs(t1) @ half_enu)
            h2 = float(np.abs(t2) @ half_enu)
            k = len(verts)
            for c1, c2 in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                v = n * half_enu[a] + c1 * h1 * t1 + c2 * h2 * t2
                w = v + uv_origin_enu + _UV_OFFSET_M
                uv = [w[0], w[1]] if a == 2 else [w[1] if a == 0 else w[0], w[2]]
                verts.append(v.tolist())
                uvs.append([uv[0] / tile_m, uv[1] / tile_m])
                nrm.append(n.tolist())
            idx += [k, k + 1, k + 2, k, k + 2, k + 3]
    return verts, idx, uvs, nrm


def cylinder_mesh(radius: float, height: float, tile_m: float, segments: int = 24) -> Mesh:
    """Side and top cap of a cylinder along local z (the bottom rests on the floor)."""
    verts: list[list[float]] = []
    idx: list[int] = []
    uvs: list[list[float]] = []
    nrm: list[list[float]] = []
    hz = height / 2.0
    circumference = 2.0 * math.pi * radius
    for i in range(segments):
        a0, a1 = 2 * math.pi * i / segments, 2 * math.pi * (i + 1) / segments
        k = len(verts)
        for a, z in ((a0, -hz), (a1, -hz), (a1, hz), (a0, hz)):
            c, s = math.cos(a), math.sin(a)
            verts.append([radius * c, radius * s, z])
            u = (_UV_OFFSET_M + circumference * (a / (2 * math.pi))) / tile_m
            uvs.append([u, (_UV_OFFSET_M + z + hz) / tile_m])
            nrm.append([c, s, 0.0])
        idx += [k, k + 1, k + 2, k, k + 2, k + 3]
    centre = len(verts)
    verts.append([0.0, 0.0, hz])
    uvs.append([_UV_OFFSET_M / tile_m] * 2)
    nrm.append([0.0, 0.0, 1.0])
    for i in range(segments):
        a = 2 * math.pi * i / segments
        verts.append([radius * math.cos(a), radius * math.sin(a), hz])
        uvs.append(
            [
                (_UV_OFFSET_M + radius * math.cos(a)) / tile_m,
                (_UV_OFFSET_M + radius * math.sin(a)) / tile_m,
            ]
        )
        nrm.append([0.0, 0.0, 1.0])
    for i in range(segments):
        idx += [centre, centre + 1 + i, centre + 1 + (i + 1) % segments]
    return verts, idx, uvs, nrm


# ---------------------------------------------------------------------------- builder


class _SceneBuilder:
    """Adds textured static bodies to one client, in NED, and remembers their names."""

    def __init__(self, client_id: int, seed: int) -> None:
        self.cid = client_id
        self.seed = seed
        self.body_names: dict[int, str] = {}
        self.floor_ids: set[int] = set()
        self._textures: dict[tuple[str, int], int] = {}
        self.styles: dict[str, str] = {}

    def texture(self, role: str, style: str, variant: int = 0) -> int:
        key = (style, variant)
        if key not in self._textures:
            tex_seed = self.seed * 1009 + variant
            path = textures.texture_path(style, tex_seed)
            self._textures[key] = pb.loadTexture(str(path), physicsClientId=self.cid)
        self.styles[role] = style
        return self._textures[key]

    def _add(
        self, name: str, col: int, vis: int, p_enu: np.ndarray, q_xyzw: Iterable[float], tex: int
    ) -> int:
        body = pb.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=col,
            baseVisualShapeIndex=vis,
            basePosition=p_enu.tolist(),
            baseOrientation=list(q_xyzw),
            physicsClientId=self.cid,
        )
        pb.changeVisualShape(
            body, -1, textureUniqueId=tex, rgbaColor=[1, 1, 1, 1], physicsClientId=self.cid
        )
        self.body_names[body] = name
        return body

    def box(
        self,
        name: str,
        lo_ned: Iterable[float],
        hi_ned: Iterable[float],
        tex: int,
        tile_m: float,
    ) -> int:
        """An axis-aligned box between two NED corners."""
        lo, hi = (
            np.asarray(list(lo_ned), dtype=np.float64),
            np.asarray(list(hi_ned), dtype=np.float64),
        )
        a, b = np.minimum(lo, hi), np.maximum(lo, hi)
        c_enu = ned_to_enu((a + b) / 2.0)
        half_enu = np.abs(R_ENU_NED @ ((b - a) / 2.0))
        v, i, uv, n = box_mesh(half_enu, c_enu, tile_m)
        vis = pb.createVisualShape(
            pb.GEOM_MESH, vertices=v, indices=i, uvs=uv, normals=n, physicsClientId=self.cid
        )
        col = pb.createCollisionShape(
            pb.GEOM_BOX, halfExtents=half_enu.tolist(), physicsClientId=self.cid
        )
        return self._add(name, col, vis, c_enu, _IDENTITY_XYZW, tex)

    def oriented_box(
        self,
        name: str,
        center_ned: np.ndarray,
        half_local: np.ndarray,
        yaw_enu_rad: float,
        tex: int,
        tile_m: float,
    ) -> int:
        """A box whose local x axis is at ``yaw_enu_rad`` from east (about ENU up)."""
        c_enu = ned_to_enu(center_ned)
        v, i, uv, n = box_mesh(np.asarray(half_local, dtype=np.float64), np.zeros(3), tile_m)
        vis = pb.createVisualShape(
            pb.GEOM_MESH, vertices=v, indices=i, uvs=uv, normals=n, physicsClientId=self.cid
        )
        col = pb.createCollisionShape(
            pb.GEOM_BOX, halfExtents=list(half_local), physicsClientId=self.cid
        )
        q = pb.getQuaternionFromEuler([0.0, 0.0, yaw_enu_rad])
        return self._add(name, col, vis, c_enu, q, tex)

    def cylinder(
        self, name: str, base_ned: np.ndarray, radius: float, height: float, tex: int, tile_m: float
    ) -> int:
        """An upright cylinder standing on ``base_ned``."""
        c_enu = ned_to_enu(
            np.asarray(base_ned, dtype=np.float64) + np.array([0.0, 0.0, -height / 2.0])
        )
        v, i, uv, n = cylinder_mesh(radius, height, tile_m)
        vis = pb.createVisualShape(
            pb.GEOM_MESH, vertices=v, indices=i, uvs=uv, normals=n, physicsClientId=self.cid
        )
        col = pb.createCollisionShape(
            pb.GEOM_CYLINDER, radius=radius, height=height, physicsClientId=self.cid
        )
        return self._add(name, col, vis, c_enu, _IDENTITY_XYZW, tex)

    def floor(
        self, lo_xy: tuple[float, float], hi_xy: tuple[float, float], tex: int, tile_m: float
    ) -> int:
        body = self.box("floor", (lo_xy[0], lo_xy[1], 0.0), (hi_xy[0], hi_xy[1], 0.1), tex, tile_m)
        self.floor_ids.add(body)
        return body

    def probe(self) -> int:
        """The vehicle's collision cylinder: invisible (alpha 0 is skipped by TinyRenderer)."""
        col = pb.createCollisionShape(
            pb.GEOM_CYLINDER,
            radius=VEHICLE_RADIUS_M,
            height=VEHICLE_HEIGHT_M,
            physicsClientId=self.cid,
        )
        body = pb.createMultiBody(
            0.0, col, -1, basePosition=_PROBE_PARK_ENU, physicsClientId=self.cid
        )
        pb.changeVisualShape(body, -1, rgbaColor=[1, 1, 1, 0], physicsClientId=self.cid)
        return body


def _reset(client_id: int) -> None:
    pb.resetSimulation(physicsClientId=client_id)
    pb.setGravity(0.0, 0.0, -9.81, physicsClientId=client_id)


def _random_light(rng: np.random.Generator) -> Lighting:
    az = rng.uniform(0.0, 2.0 * math.pi)
    el = math.radians(rng.uniform(35.0, 80.0))
    direction = np.array([math.cos(el) * math.cos(az), math.cos(el) * math.sin(az), -math.sin(el)])
    tint = rng.uniform(0.85, 1.0, size=3)
    tint = tint / tint.max()
    return Lighting(
        direction_ned=direction,
        color_rgb=(float(tint[0]), float(tint[1]), float(tint[2])),
        ambient=float(rng.uniform(0.45, 0.7)),
        diffuse=float(rng.uniform(0.3, 0.55)),
        specular=float(rng.uniform(0.0, 0.12)),
    )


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


@dataclass
class _Aabb:
    lo: np.ndarray
    hi: np.ndarray

    def overlaps(self, other: _Aabb, margin: float) -> bool:
        return bool(
            np.all(self.lo[:2] - margin < other.hi[:2])
            and np.all(other.lo[:2] - margin < self.hi[:2])
        )


_FURNITURE_KINDS = ("table", "cabinet", "stool", "crate")


def _path_clear(lo: np.ndarray, hi: np.ndarray, wall_x: float, offset: float) -> bool:
    """True if the NED box [lo, hi] (x, y) keeps clear of the straight path spawn -> door
    -> far room (0.75 m either side before the wall, 0.85 m after) and of the spawn."""
    for x in np.linspace(lo[0], hi[0], 5):
        if x < wall_x:
            path_y, clear = offset * max(float(x), 0.0) / wall_x, 0.75
        else:
            path_y, clear = offset, 0.85
        if lo[1] - clear < path_y < hi[1] + clear:
            return False
    nearest = np.clip(0.0, lo[:2], hi[:2])
    return float(np.hypot(nearest[0], nearest[1])) > 0.9


def _place_furniture(
    rng: np.random.Generator,
    x_range: tuple[float, float],
    count: int,
    y_range: tuple[float, float],
    clear: Callable[[np.ndarray, np.ndarray], bool],
    occupied: list[_Aabb],
    n_textures: int,
) -> list[dict[str, Any]]:
    """Rejection-sample up to ``count`` pieces in the x/y ranges, each one for which
    ``clear(lo, hi)`` holds (the NED box keeps clear of the scene's path); appends to
    ``occupied``."""
    placed: list[dict[str, Any]] = []
    for _ in range(count):
        kind = str(rng.choice(_FURNITURE_KINDS))
        if kind == "table":
            size = (rng.uniform(0.5, 0.9), rng.uniform(0.7, 1.3), rng.uniform(0.7, 0.8))
        elif kind == "cabinet":
            size = (rng.uniform(0.4, 0.6), rng.uniform(0.6, 1.2), rng.uniform(0.9, 1.9))
        elif kind == "stool":
            r = rng.uniform(0.15, 0.25)
            size = (2 * r, 2 * r, rng.uniform(0.45, 0.75))
        else:
            size = (rng.uniform(0.3, 0.6), rng.uniform(0.3, 0.6), rng.uniform(0.3, 0.6))
        half = np.array(size[:2]) / 2.0
        texture = int(rng.integers(0, n_textures))
        if x_range[1] - x_range[0] <= 2 * half[0] or y_range[1] - y_range[0] <= 2 * half[1] + 0.1:
            continue
        for _try in range(40):
            cx = rng.uniform(x_range[0] + half[0], x_range[1] - half[0])
            cy = rng.uniform(y_range[0] + 0.05 + half[1], y_range[1] - 0.05 - half[1])
            box = _Aabb(
                np.array([cx - half[0], cy - half[1], 0.0]),
                np.array([cx + half[0], cy + half[1], 0.0]),
            )
            if clear(box.lo, box.hi) and not any(box.overlaps(o, 0.15) for o in occupied):
                occupied.append(box)
                placed.append(
                    {
                        "kind": kind,
                        "lo_ned": box.lo[:2].tolist(),
                        "hi_ned": box.hi[:2].tolist(),
                        "height_m": float(size[2]),
                        "texture": texture,
                    }
                )
                break
    return placed


@dataclass(frozen=True)
class _Rooms:
    """The two rooms' shell (NED): the near room from ``back_x`` to the door wall at
    ``wall_x``, the far room on to ``far_x``, both between ``west_y`` and ``east_y``;
    the textures of their walls, floors and ceilings."""

    back_x: float
    wall_x: float
    far_x: float
    west_y: float
    east_y: float
    ceiling: float
    near_wall: int
    far_wall: int
    floor: int
    ceiling_tex: int
    wall_tile: float
    floor_tile: float
    shell: float = 0.2  # outer wall thickness


def _near_shell(b: _SceneBuilder, r: _Rooms) -> None:
    """The near room's side walls, floor and ceiling (after the door wall: front to back)."""
    y0, y1 = r.west_y - r.shell, r.east_y + r.shell
    b.box(
        "wall_left", (r.back_x, y0, 0.0), (r.wall_x, r.west_y, -r.ceiling), r.near_wall, r.wall_tile
    )
    b.box(
        "wall_right",
        (r.back_x, r.east_y, 0.0),
        (r.wall_x, y1, -r.ceiling),
        r.near_wall,
        r.wall_tile,
    )
    b.floor((r.back_x, r.west_y), (r.wall_x, r.east_y), r.floor, r.floor_tile)
    b.box(
        "ceiling",
        (r.back_x, r.west_y, -r.ceiling - r.shell),
        (r.wall_x, r.east_y, -r.ceiling),
        r.ceiling_tex,
        2.5,
    )


def _far_shell(b: _SceneBuilder, r: _Rooms) -> None:
    """The far room's walls, floor and ceiling, then the near room's back wall (the last
    seen from the spawn)."""
    x0, x1, y0, y1 = r.back_x - r.shell, r.far_x + r.shell, r.west_y - r.shell, r.east_y + r.shell
    b.box(
        "wall_left", (r.wall_x, y0, 0.0), (r.far_x, r.west_y, -r.ceiling), r.far_wall, r.wall_tile
    )
    b.box(
        "wall_right", (r.wall_x, r.east_y, 0.0), (r.far_x, y1, -r.ceiling), r.far_wall, r.wall_tile
    )
    b.box("wall_far", (r.far_x, y0, 0.0), (x1, y1, -r.ceiling), r.far_wall, r.wall_tile)
    b.floor((r.wall_x, r.west_y), (r.far_x, r.east_y), r.floor, r.floor_tile)
    b.box(
        "ceiling",
        (r.wall_x, r.west_y, -r.ceiling - r.shell),
        (r.far_x, r.east_y, -r.ceiling),
        r.ceiling_tex,
        2.5,
    )
    b.box("wall_back", (x0, y0, 0.0), (r.back_x, y1, -r.ceiling), r.near_wall, r.wall_tile)


def _add_furniture(
    b: _SceneBuilder, item: dict[str, Any], tex_ids: list[int], counters: dict[str, int]
) -> None:
    kind = item["kind"]
    k = counters.get(kind, 0)
    counters[kind] = k + 1
    label = item["name"] = f"{kind}_{k}"
    lo, hi, height = np.array(item["lo_ned"]), np.array(item["hi_ned"]), item["height_m"]
    tex = tex_ids[item["texture"]]
    if kind == "stool":
        centre = (lo + hi) / 2.0
        b.cylinder(
            label,
            np.array([centre[0], centre[1], 0.0]),
            float(hi[0] - lo[0]) / 2.0,
            height,
            tex,
            0.8,
        )
    elif kind == "table":
        top, leg = 0.04, 0.05
        b.box(label, (lo[0], lo[1], -(height - top)), (hi[0], hi[1], -height), tex, 1.0)
        for lx, ly in (
            (lo[0], lo[1]),
            (hi[0] - leg, lo[1]),
            (lo[0], hi[1] - leg),
            (hi[0] - leg, hi[1] - leg),
        ):
            b.box(label, (lx, ly, 0.0), (lx + leg, ly + leg, -(height - top)), tex, 1.0)
    else:
        b.box(label, (lo[0], lo[1], 0.0), (hi[0], hi[1], -height), tex, 1.0)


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
