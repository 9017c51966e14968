"""Adding textured bodies to a PyBullet client (:class:`_SceneBuilder`), resetting it,
and drawing a scene's random light."""

from __future__ import annotations

import math
from collections.abc import Iterable

import numpy as np
import pybullet as pb

from i2s_flight.frames import R_ENU_NED
from sitl import textures
from sitl.meshes import box_mesh, cylinder_mesh
from sitl.scene import (
    _IDENTITY_XYZW,
    _PROBE_PARK_ENU,
    VEHICLE_HEIGHT_M,
    VEHICLE_RADIUS_M,
    Lighting,
    ned_to_enu,
)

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
