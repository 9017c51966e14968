"""Reach tasks: a prompt, objects on the table, and the expert pre-grasp pose of the
wrist camera. Chosen by name from :data:`TASKS` (:func:`get_task`).

Every task builds its objects from textured primitives (:mod:`manipulation.task_objects`)
in the arm's base frame (z up, table top at z = 0, the arm at the origin facing +x), at
seeded positions within reach (polar: ``r`` from the base, ``bearing`` from +x) and
seeded yaws. The pre-grasp pose either looks straight down from ``TOP_STANDOFF_M``
above the target's top face (``red_cube``, ``sorter_round``, ``stack_top``; image down
toward the arm's base) or faces the target from ``FRONT_STANDOFF_M`` (``charger``: 40
deg above the socket's normal; ``window``: 20 deg above the handle's).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from i2s_flight.registry import Registry
from manipulation.poses import look_at, yaw_axes

if TYPE_CHECKING:  # tasks.py imports no PyBullet: the core may list tasks without it
    from manipulation.task_objects import SceneBuilder

RGB = tuple[float, float, float]
TOP_STANDOFF_M = 0.15
FRONT_STANDOFF_M = 0.16
PALETTE: dict[str, RGB] = {
    "red": (0.86, 0.12, 0.10),
    "green": (0.16, 0.66, 0.22),
    "blue": (0.16, 0.32, 0.88),
    "yellow": (0.92, 0.80, 0.16),
    "purple": (0.56, 0.22, 0.72),
    "cyan": (0.12, 0.70, 0.76),
    "white": (0.92, 0.92, 0.90),
    "orange": (0.95, 0.50, 0.10),
}
_DARK = (0.08, 0.08, 0.10)
_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class TaskLayout:
    """What a task built: the target's name, the point that must be in view (its centre
    or its feature), and the expert pre-grasp camera pose."""

    target: str
    view_point_m: np.ndarray
    T_base_cam_goal: np.ndarray


class ReachTask(Protocol):
    name: str
    prompt: str

    def build(self, scene: SceneBuilder, rng: np.random.Generator) -> TaskLayout:
        """Add the task's objects to ``scene``; everything random comes from ``rng``."""
        ...


TASKS: Registry[ReachTask] = Registry("reach task")


def get_task(name: str) -> ReachTask:
    """The task called ``name``; KeyError listing the known ones otherwise."""
    return TASKS.create(name)


# ---------------------------------------------------------------------------- helpers


def polar(r_m: float, bearing_rad: float, z_m: float = 0.0) -> np.ndarray:
    return np.array([r_m * math.cos(bearing_rad), r_m * math.sin(bearing_rad), z_m])


def toward_base(p_m: np.ndarray) -> np.ndarray:
    """Horizontal unit vector from ``p_m`` toward the arm's base."""
    d = -np.array([p_m[0], p_m[1], 0.0])
    return d / np.linalg.norm(d)


def top_down_goal(p_top_m: np.ndarray, standoff_m: float = TOP_STANDOFF_M) -> np.ndarray:
    """Looking straight down at ``p_top_m`` from ``standoff_m`` above, image down toward
    the base."""
    p = np.asarray(p_top_m, dtype=np.float64)
    return look_at(p + standoff_m * _UP, p, toward_base(p))


def front_goal(
    p_m: np.ndarray, normal: np.ndarray, elevation_deg: float, standoff_m: float = FRONT_STANDOFF_M
) -> np.ndarray:
    """Facing ``p_m`` from ``standoff_m`` along the horizontal ``normal`` raised by
    ``elevation_deg``, image down as gravity."""
    el = math.radians(elevation_deg)
    d = math.cos(el) * np.asarray(normal, dtype=np.float64) + math.sin(el) * _UP
    return look_at(np.asarray(p_m) + standoff_m * d, p_m, -_UP)


def _jitter(rgb: RGB, rng: np.random.Generator) -> RGB:
    r, g, b = (float(np.clip(c + rng.uniform(-0.05, 0.05), 0.0, 1.0)) for c in rgb)
    return (r, g, b)


def _free_spot(
    rng: np.random.Generator,
    taken: list[tuple[np.ndarray, float]],
    radius_m: float,
    r_range: tuple[float, float],
    bearing_deg: float,
) -> np.ndarray | None:
    """A table spot (polar ranges) whose disc of ``radius_m`` keeps clear of ``taken``."""
    for _ in range(60):
        p = polar(rng.uniform(*r_range), math.radians(rng.uniform(-bearing_deg, bearing_deg)))
        if all(np.linalg.norm(p[:2] - q[:2]) > radius_m + rq for q, rq in taken):
            return p
    return None


def _distractors(
    scene: SceneBuilder,
    rng: np.random.Generator,
    taken: list[tuple[np.ndarray, float]],
    count: int,
    colours: list[str],
    r_range: tuple[float, float] = (0.30, 0.62),
) -> None:
    """``count`` cubes of the given colours on free spots (fewer if the table is full)."""
    for k in range(count):
        size = float(rng.uniform(0.035, 0.055))
        p = _free_spot(rng, taken, 0.75 * size + 0.03, r_range, 50.0)
        if p is None:
            return
        name = colours[k % len(colours)]
        p[2] = size / 2.0
        scene.box(
            f"{name}_cube_{k}",
            p,
            (size, size, size),
            yaw_rad=float(rng.uniform(0, math.pi / 2)),
            rgb=_jitter(PALETTE[name], rng),
            tex=scene.speckle_texture(2),
            tile_m=0.25,
        )
        taken.append((p, 0.75 * size))


def _other_colours(rng: np.random.Generator, exclude: tuple[str, ...]) -> list[str]:
    names = [c for c in PALETTE if c not in exclude]
    return [names[i] for i in rng.permutation(len(names))]


# ---------------------------------------------------------------------------- tasks


@dataclass(frozen=True)
class RedCube:
    name: str = "red_cube"
    prompt: str = "reach the red cube"

    def build(self, scene: SceneBuilder, rng: np.random.Generator) -> TaskLayout:
        size = float(rng.uniform(0.04, 0.055))
        p = polar(rng.uniform(0.36, 0.52), math.radians(rng.uniform(-30, 30)), size / 2.0)
        scene.box(
            "red_cube",
            p,
            (size, size, size),
            yaw_rad=float(rng.uniform(0, math.pi / 2)),
            rgb=_jitter(PALETTE["red"], rng),
            tex=scene.speckle_texture(1),
            tile_m=0.25,
        )
        taken = [(p, 0.75 * size + 0.04)]
        colours = _other_colours(rng, ("red", "orange"))
        _distractors(scene, rng, taken, int(rng.integers(2, 5)), colours)
        top = p + np.array([0.0, 0.0, size / 2.0])
        return TaskLayout("red_cube", p.copy(), top_down_goal(top))


@dataclass(frozen=True)
class Charger:
    name: str = "charger"
    prompt: str = "reach the charger socket"

    def build(self, scene: SceneBuilder, rng: np.random.Generator) -> TaskLayout:
        depth, width, height = (
            rng.uniform(0.06, 0.08),
            rng.uniform(0.08, 0.1),
            rng.uniform(0.05, 0.07),
        )
        bearing = math.radians(rng.uniform(-30, 30))
        p = polar(rng.uniform(0.55, 0.65), bearing, height / 2.0)
        # The socket face (local -x) turned toward the base, give or take 25 deg.
        yaw = bearing + math.radians(rng.uniform(-25, 25))
        ax, ay = yaw_axes(yaw)
        body_rgb = _jitter(PALETTE[str(rng.choice(["white", "blue", "yellow"]))], rng)
        scene.box(
            "charger", p, (depth, width, height), yaw_rad=yaw, rgb=body_rgb,
            tex=scene.speckle_texture(1), tile_m=0.25,
        )  # fmt: skip
        socket = p - (depth / 2.0 + 0.0015) * ax
        scene.box(
            "charger_socket", socket, (0.003, 0.05, 0.032), yaw_rad=yaw, rgb=_DARK,
            tex=scene.speckle_texture(2), collide=False,
        )  # fmt: skip
        for k, side in enumerate((-1.0, 1.0)):
            slot = socket - 0.002 * ax + side * 0.011 * ay
            scene.box(
                f"charger_slot_{k}", slot, (0.002, 0.006, 0.014), yaw_rad=yaw,
                rgb=(0.75, 0.72, 0.55), tex=scene.speckle_texture(3), collide=False,
            )  # fmt: skip
        taken = [(p, 0.09)]
        _distractors(scene, rng, taken, int(rng.integers(1, 3)), _other_colours(rng, ()))
        return TaskLayout("charger", socket.copy(), front_goal(socket, -ax, elevation_deg=40.0))


@dataclass(frozen=True)
class Window:
    name: str = "window"
    prompt: str = "reach the window handle"

    def build(self, scene: SceneBuilder, rng: np.random.Generator) -> TaskLayout:
        width, height = rng.uniform(0.32, 0.4), rng.uniform(0.26, 0.32)
        bearing = math.radians(rng.uniform(-20, 20))
        p = polar(rng.uniform(0.62, 0.7), bearing, height / 2.0)
        yaw = bearing + math.radians(rng.uniform(-15, 15))
        ax, ay = yaw_axes(yaw)  # ax: the panel's normal away from the base
        glass = (0.7 + 0.2 * rng.uniform(), 0.8 + 0.15 * rng.uniform(), 0.9)
        scene.box(
            "window_panel", p, (0.01, width, height), yaw_rad=yaw, rgb=glass,
            tex=scene.speckle_texture(1), tile_m=0.3,
        )  # fmt: skip
        frame_rgb = _jitter((0.75, 0.55, 0.35), rng)
        bar = 0.025
        wood = scene.style_texture("wood", 2)
        for k, (du, dz, su, sz) in enumerate(
            (
                (0.0, height / 2 - bar / 2, width, bar),
                (0.0, -height / 2 + bar / 2, width, bar),
                (width / 2 - bar / 2, 0.0, bar, height - 2 * bar),
                (-width / 2 + bar / 2, 0.0, bar, height - 2 * bar),
            )
        ):
            c = p - 0.008 * ax + du * ay + np.array([0.0, 0.0, dz])
            scene.box(
                f"window_frame_{k}", c, (0.02, su, sz), yaw_rad=yaw, rgb=frame_rgb,
                tex=wood, tile_m=0.25,
            )  # fmt: skip
        length = float(rng.uniform(0.08, 0.1))
        z = float(rng.uniform(0.13, 0.19))
        u = float(rng.uniform(-0.08, 0.08))
        handle = p - 0.045 * ax + u * ay
        handle[2] = z
        metal = _jitter((0.55, 0.56, 0.6), rng)
        scene.box(
            "window_handle", handle, (0.015, length, 0.015), yaw_rad=yaw, rgb=metal,
            tex=scene.speckle_texture(3), tile_m=0.3,
        )  # fmt: skip
        for k, side in enumerate((-1.0, 1.0)):
            post = p - 0.025 * ax + (u + side * (length / 2 - 0.012)) * ay
            post[2] = z
            scene.box(
                f"window_handle_post_{k}", post, (0.03, 0.01, 0.01), yaw_rad=yaw, rgb=metal,
                tex=scene.speckle_texture(3), tile_m=0.3,
            )  # fmt: skip
        return TaskLayout("window_handle", handle.copy(), front_goal(handle, -ax, 20.0))


@dataclass(frozen=True)
class SorterRound:
    name: str = "sorter_round"
    prompt: str = "reach the round hole of the shape sorter"

    def build(self, scene: SceneBuilder, rng: np.random.Generator) -> TaskLayout:
        side, height = rng.uniform(0.14, 0.18), rng.uniform(0.07, 0.09)
        p = polar(rng.uniform(0.4, 0.52), math.radians(rng.uniform(-30, 30)), height / 2.0)
        yaw = float(rng.uniform(0, 2 * math.pi))
        ax, ay = yaw_axes(yaw)
        colour = str(rng.choice(["blue", "yellow", "green", "purple"]))
        scene.box(
            "sorter", p, (side, side, height), yaw_rad=yaw, rgb=_jitter(PALETTE[colour], rng),
            tex=scene.speckle_texture(1), tile_m=0.25,
        )  # fmt: skip
        corners = [(-1, -1), (-1, 1), (1, -1), (1, 1)]
        order = rng.permutation(4)[:3]
        offset = side * 0.24
        z = p[2] + height / 2.0 + 0.001
        holes = {}
        for shape, k in zip(("round", "square", "triangle"), order, strict=True):
            su, sv = corners[int(k)]
            c = p + offset * (su * ax + sv * ay)
            c[2] = z
            holes[shape] = c
            tex = scene.speckle_texture(2)
            if shape == "square":
                scene.box(
                    "sorter_square_hole", c, (0.036, 0.036, 0.002), yaw_rad=yaw, rgb=_DARK,
                    tex=tex, collide=False,
                )  # fmt: skip
            else:
                scene.cylinder(
                    f"sorter_{shape}_hole", c, 0.02 if shape == "round" else 0.025, 0.002,
                    yaw_rad=yaw, rgb=_DARK, tex=tex, segments=24 if shape == "round" else 3,
                    collide=False,
                )  # fmt: skip
        round_top = holes["round"] + np.array([0.0, 0.0, 0.001])
        return TaskLayout("sorter_round_hole", holes["round"].copy(), top_down_goal(round_top))


@dataclass(frozen=True)
class StackTop:
    name: str = "stack_top"
    prompt: str = "reach the top block of the stack"

    def build(self, scene: SceneBuilder, rng: np.random.Generator) -> TaskLayout:
        n = int(rng.integers(2, 4))
        p0 = polar(rng.uniform(0.38, 0.52), math.radians(rng.uniform(-30, 30)))
        yaw0 = float(rng.uniform(0, math.pi / 2))
        colours = _other_colours(rng, ())
        size, z, c = float(rng.uniform(0.06, 0.07)), 0.0, p0.copy()
        for k in range(n):
            h = size * float(rng.uniform(0.75, 0.95))
            c = p0 + np.array([*rng.uniform(-0.005, 0.005, 2), z + h / 2.0])
            scene.box(
                f"stack_block_{k}", c, (size, size, h),
                yaw_rad=yaw0 + math.radians(rng.uniform(-15, 15)),
                rgb=_jitter(PALETTE[colours[k]], rng), tex=scene.speckle_texture(1 + k),
                tile_m=0.25,
            )  # fmt: skip
            z += h
            size -= float(rng.uniform(0.0, 0.01))
        top = np.array([c[0], c[1], z])
        taken = [(p0, 0.1)]
        _distractors(scene, rng, taken, int(rng.integers(1, 3)), colours[n:])
        return TaskLayout(f"stack_block_{n - 1}", c.copy(), top_down_goal(top))


for _task in (RedCube, Charger, Window, SorterRound, StackTop):
    TASKS.register(_task.name)(_task)  # type: ignore[arg-type]
