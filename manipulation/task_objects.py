"""Textured primitives for the arm's scenes: boxes and (n-sided) cylinders on one PyBullet
client, in the arm's base frame (z up, the table top at z = 0).

Textures come from :mod:`sitl.textures` (the SITL shim's procedural styles) plus a grey
speckle that :meth:`SceneBuilder.box` tints with the object's colour (TinyRenderer
multiplies the texture by ``rgbaColor``), so a "red cube" is red and still has the
fine detail optical flow needs. Meshes are the SITL world's box and cylinder meshes
(texture coordinates in metres / ``tile_m``, faces counter-clockwise from outside).

PyBullet keeps every texture it loads until the process exits, so textures are drawn
from bounded pools of variants (:func:`texture_variant`) and loaded once per client: a
process that builds many worlds holds at most ~600 textures (~120 MB) for them.
"""

from __future__ import annotations

import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pybullet as pb

from i2s_flight.frames import matrix_to_quat
from manipulation.poses import yaw_matrix
from sitl import textures
from sitl.world import box_mesh, cylinder_mesh  # the shim's meshes, reused as they are

SPECKLE_VERSION = 1
TEXTURE_SIZE = 256
# Texture variants per role (the style's pool; evaluation seeds, >= 1,000,000, draw from
# a pool of their own). Bounded, because PyBullet keeps every loaded texture (~0.2 MB each).
STYLE_POOL = 64
SPECKLE_POOL = 16
_EVAL_POOL_OFFSET = 100_000
_EVAL_SEED_START = 1_000_000  # = i2s_flight.datasets.format.EVAL_SEED_START


def texture_variant(seed: int, role: int, pool: int = STYLE_POOL) -> int:
    """The texture seed of ``role`` in world ``seed``: one of ``pool`` variants, from a
    separate pool for held-out (evaluation) seeds."""
    base = _EVAL_POOL_OFFSET if seed >= _EVAL_SEED_START else 0
    return base + 1000 * role + (seed * 7919 + role * 104_729) % pool


def speckle_texture_path(seed: int, size: int = TEXTURE_SIZE) -> Path:
    """A light grey, tileable mottle (3-texel and coarser detail) to be tinted; cached
    beside the SITL textures."""
    path = textures.cache_dir() / f"speckle_{seed}_{size}_v{SPECKLE_VERSION}.png"
    if path.exists():
        return path
    rng = np.random.default_rng([seed, 0x5BEC])
    fine = textures.fractal_noise(rng, size, beta=1.0, min_period_px=3, max_period_px=16)
    mid = textures.fractal_noise(rng, size, beta=2.0, min_period_px=6, max_period_px=96)
    grey = np.clip(0.78 + 0.10 * fine + 0.10 * mid, 0.0, 1.0)
    img = np.rint(np.repeat(grey[:, :, None], 3, axis=2) * 255.0).astype(np.uint8)
    fd, tmp = tempfile.mkstemp(suffix=".png", dir=path.parent)
    os.close(fd)
    try:
        if not cv2.imwrite(tmp, img, [cv2.IMWRITE_PNG_COMPRESSION, 1]):
            raise OSError(f"could not write texture {tmp}")
        os.replace(tmp, path)  # atomic: several processes may build scenes at once
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return path


@dataclass(frozen=True)
class ObjectInfo:
    """One body of a scene: centre ``p_m`` and orientation in the base frame, full
    extents ``size_m`` along its own axes (a cylinder: 2r, 2r, h)."""

    name: str
    shape: str  # "box" or "cylinder"
    p_m: np.ndarray
    q_wxyz: np.ndarray
    size_m: np.ndarray
    rgb: tuple[float, float, float] = (1.0, 1.0, 1.0)

    @property
    def top_z_m(self) -> float:
        return float(self.p_m[2] + self.size_m[2] / 2.0)

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "shape": self.shape,
            "p_m": [float(v) for v in self.p_m],
            "q_wxyz": [float(v) for v in self.q_wxyz],
            "size_m": [float(v) for v in self.size_m],
            "rgb": [float(v) for v in self.rgb],
        }


@dataclass
class SceneBuilder:
    """Adds static textured bodies to ``client_id`` and records them. ``texture_ids``:
    the client's loaded textures by file (shared across resets of one client)."""

    client_id: int
    seed: int
    texture_ids: dict[str, int] = field(default_factory=dict)
    body_names: dict[int, str] = field(default_factory=dict)
    objects: list[ObjectInfo] = field(default_factory=list)

    def _load(self, path: Path) -> int:
        key = str(path)
        if key not in self.texture_ids:
            self.texture_ids[key] = pb.loadTexture(key, physicsClientId=self.client_id)
        return self.texture_ids[key]

    def style_texture(self, style: str, role: int) -> int:
        """A :mod:`sitl.textures` style (``wood``, ``tiles``, ``plaster`` ...)."""
        return self._load(
            textures.texture_path(style, texture_variant(self.seed, role), TEXTURE_SIZE)
        )

    def speckle_texture(self, role: int) -> int:
        """The grey speckle to tint (``role``: 1 the main object, 2 others, 3 small parts)."""
        return self._load(speckle_texture_path(texture_variant(self.seed, role, SPECKLE_POOL)))

    def _add(
        self,
        info: ObjectInfo,
        col: int,
        vis: int,
        tex: int,
    ) -> ObjectInfo:
        if info.name in self.body_names.values():
            raise ValueError(f"SceneBuilder: body name {info.name!r} is used twice")
        q = info.q_wxyz
        body = pb.createMultiBody(
            baseMass=0.0,
            baseCollisionShapeIndex=col,
            baseVisualShapeIndex=vis,
            basePosition=[float(v) for v in info.p_m],
            baseOrientation=[float(q[1]), float(q[2]), float(q[3]), float(q[0])],
            physicsClientId=self.client_id,
        )
        pb.changeVisualShape(
            body,
            -1,
            textureUniqueId=tex,
            rgbaColor=[*info.rgb, 1.0],
            physicsClientId=self.client_id,
        )
        self.body_names[body] = info.name
        self.objects.append(info)
        return info

    def box(
        self,
        name: str,
        p_m: np.ndarray,
        size_m: tuple[float, float, float],
        *,
        yaw_rad: float = 0.0,
        rgb: tuple[float, float, float] = (1.0, 1.0, 1.0),
        tex: int,
        tile_m: float = 0.25,
        collide: bool = True,
    ) -> ObjectInfo:
        """A box of full extents ``size_m`` centred at ``p_m``, turned ``yaw_rad`` about z.
        ``collide=False``: visual only (decals drawn on another body's face)."""
        half = np.asarray(size_m, dtype=np.float64) / 2.0
        v, i, uv, n = box_mesh(half, np.zeros(3), tile_m)
        cid = self.client_id
        vis = pb.createVisualShape(
            pb.GEOM_MESH, vertices=v, indices=i, uvs=uv, normals=n, physicsClientId=cid
        )
        col = (
            pb.createCollisionShape(pb.GEOM_BOX, halfExtents=half.tolist(), physicsClientId=cid)
            if collide
            else -1
        )
        info = ObjectInfo(
            name=name,
            shape="box",
            p_m=np.asarray(p_m, dtype=np.float64).reshape(3),
            q_wxyz=matrix_to_quat(yaw_matrix(yaw_rad)),
            size_m=2.0 * half,
            rgb=tuple(float(c) for c in rgb),  # type: ignore[arg-type]
        )
        return self._add(info, col, vis, tex)

    def cylinder(
        self,
        name: str,
        p_m: np.ndarray,
        radius_m: float,
        height_m: float,
        *,
        yaw_rad: float = 0.0,
        rgb: tuple[float, float, float] = (1.0, 1.0, 1.0),
        tex: int,
        tile_m: float = 0.25,
        segments: int = 24,
        collide: bool = True,
    ) -> ObjectInfo:
        """An upright prism of ``segments`` sides (24: a cylinder, 3: a triangle) centred
        at ``p_m``; collisions use the round cylinder."""
        v, i, uv, n = cylinder_mesh(radius_m, height_m, tile_m, segments=segments)
        cid = self.client_id
        vis = pb.createVisualShape(
            pb.GEOM_MESH, vertices=v, indices=i, uvs=uv, normals=n, physicsClientId=cid
        )
        col = (
            pb.createCollisionShape(
                pb.GEOM_CYLINDER, radius=radius_m, height=height_m, physicsClientId=cid
            )
            if collide
            else -1
        )
        info = ObjectInfo(
            name=name,
            shape="cylinder",
            p_m=np.asarray(p_m, dtype=np.float64).reshape(3),
            q_wxyz=matrix_to_quat(yaw_matrix(yaw_rad)),
            size_m=np.array([2.0 * radius_m, 2.0 * radius_m, height_m]),
            rgb=tuple(float(c) for c in rgb),  # type: ignore[arg-type]
        )
        return self._add(info, col, vis, tex)

    def remove_all(self) -> None:
        for body in self.body_names:
            pb.removeBody(body, physicsClientId=self.client_id)
        self.body_names = {}
        self.objects = []
