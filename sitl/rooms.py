"""Rooms and furniture for the door scenes: the near and far rooms' shells, furniture
placed clear of the path through the door."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from sitl.scene_builder import _SceneBuilder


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
