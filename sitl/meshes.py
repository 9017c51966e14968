"""Textured box and cylinder meshes (vertices, indices, normals, UVs) for PyBullet
visual shapes, UVs in world metres so textures tile at a fixed size."""

from __future__ import annotations

import math

import numpy as np

# Texture coordinates stay positive (TinyRenderer wraps with modf, which keeps the sign).
_UV_OFFSET_M = 64.0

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
