"""Views at sampled poses with the ``warp`` foresight's targets: ``i2s-flight dataset door-poses``.

The image-pair datasets (:mod:`sitl.dataset_door`) hold the views along one expert
path per room. A flight is never exactly on that path, and the ``warp`` editor answers
"where should the camera go next" from the view alone, so it learns from views at poses
spread around the paths flights take, each with the oracle's answer from there
(:func:`~i2s_flight.foresight.warp_geometry.warp_target`: the expert path replanned from
that pose, its first waypoint ``spacing_m`` ahead).

Per world seed (``np.random.default_rng([seed, POSE_STREAM])``), in the ``door`` world:

1. The take-off pose: the spawn, 1.0-1.4 m up, the spawn's heading.
2. The expert path from there; ``samples`` poses drawn on it (arc length uniform; a
   sixth at the start, a sixth within 0.3 m of its end, where the answer is "stay", and
   a sixth past its end, up to ``close_m`` nearer the wall, where the answer is "back
   off to the standoff"), each moved by up to ``jitter_m`` horizontally, ``jitter_m / 2``
   vertically and ``jitter_deg`` of heading, as a flight strays from the path; a pose
   that would touch something or leave the room is drawn again.

   Why the last two (generator version 2): flights stray further than version 1's
   views (0.3 m, 12 deg, never nearer the wall than the standoff less 0.3 m). On the
   strict shim the servo stood 0.4-0.7 m from the wall, where version 1's model read
   the wall 1.3-2.4 m away, and 45-80 deg off the door's bearing (rooms 1000012,
   1000019 and 1000023 of the held-out set).
3. For each: the view (``size`` px), the six target numbers, and the view at the target
   pose (the oracle's subgoal, for measuring subgoal quality).

Written in shards of ``SHARD_SEEDS`` seeds (``shards/NNNNNN.npz``, atomic), so an
interrupted run resumes where it stopped; ``manifest.json`` records the arguments and
a rerun with other arguments is refused. ``--jobs`` worker processes, one PyBullet
client each.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from i2s_flight.datasets.format import EVAL_SEED_START
from i2s_flight.datasets.poses import KIND, generate_shards

GENERATOR_VERSION = 2
POSE_STREAM = 0x5EED
SHARD_SEEDS = 20
_TRIES = 50


@dataclass(frozen=True)
class DoorPosesConfig:
    seeds: int = 400  # world seeds, from seed_start
    seed_start: int = 0
    samples: int = 24  # poses per world
    size: int = 64
    spacing_m: float = 0.6
    standoff_m: float = 1.0
    jitter_m: float = 0.3
    jitter_deg: float = 24.0
    close_m: float = 0.6  # how far past the standoff, towards the wall, a sixth may go
    vfov_deg: float = 60.0

    def __post_init__(self) -> None:
        if self.seeds < 1 or self.samples < 1:
            raise ValueError(
                f"door-poses: need >= 1 seed and sample, got {self.seeds}, {self.samples}"
            )
        if not 0.0 <= self.close_m < self.standoff_m:
            raise ValueError(
                f"door-poses: close_m must be 0..standoff_m ({self.standoff_m}), got {self.close_m}"
            )
        if not 0.0 <= self.jitter_deg <= 90.0:
            raise ValueError(f"door-poses: --jitter-deg must be 0..90, got {self.jitter_deg}")
        if not 16 <= self.size <= 512:
            raise ValueError(f"door-poses: --size must be 16..512 px, got {self.size}")
        last = self.seed_start + self.seeds - 1
        if self.seed_start < EVAL_SEED_START <= last:
            raise ValueError(
                f"door-poses: seeds {self.seed_start}..{last} straddle the held-out range "
                f">= {EVAL_SEED_START}; keep a set on one side"
            )

    @property
    def split(self) -> str:
        return "eval" if self.seed_start >= EVAL_SEED_START else "train"

    def manifest(self) -> dict[str, Any]:
        return {
            "kind": KIND,
            "generator_version": GENERATOR_VERSION,
            "split": self.split,
            **asdict(self),
        }


def _camera_T(p_cam: np.ndarray, heading: float) -> np.ndarray:
    from i2s_flight.foresight.oracle import camera_rotation
    from i2s_flight.frames import make_transform

    return make_transform(camera_rotation(heading, 0.0), p_cam)


def render_seed(seed: int, config: DoorPosesConfig, client_id: int) -> dict[str, np.ndarray]:
    """Steps 1-3 for one world seed on an open PyBullet client."""
    from i2s_flight.foresight.oracle import DoorGeometry, camera_heading_elevation, expert_path
    from i2s_flight.foresight.warp_geometry import warp_params_between
    from sitl.camera import CameraRenderer, CameraSpec
    from sitl.world import build_world

    world = build_world("door", seed, client_id)
    try:
        assert world.door is not None
        door = DoorGeometry.from_json(world.door.to_json())
        rng = np.random.default_rng([seed, POSE_STREAM])
        yaw = float(world.spawn_yaw_rad)
        forward = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        height = float(rng.uniform(1.0, 1.4))
        T0 = _camera_T(np.array([0.0, 0.0, -height]) + 0.1 * forward, yaw)
        path = expert_path(T0, door, spacing_m=0.05, standoff_m=config.standoff_m)
        poses = [T0, *path.waypoints]
        spec = CameraSpec(width=config.size, height=config.size, vfov_deg=config.vfov_deg)
        renderer = CameraRenderer(world, spec)
        images, targets, next_images, cams = [], [], [], []
        n = len(poses)
        for k in range(config.samples):
            part = k % 6
            for _ in range(_TRIES):
                if part == 0:
                    i = 0
                elif part in (1, 2):
                    i = int(rng.integers(max(0, n - 7), n))  # within 0.3 m of the end
                else:
                    i = int(rng.integers(0, n))
                base = poses[i]
                heading, _ = camera_heading_elevation(base[:3, :3])
                r = config.jitter_m * math.sqrt(float(rng.uniform()))
                a = float(rng.uniform(0, 2 * math.pi))
                dz = float(rng.uniform(-0.5, 0.5)) * config.jitter_m
                p = base[:3, 3] + np.array([r * math.cos(a), r * math.sin(a), dz])
                if part == 2:  # past the end, towards the wall
                    p = p + float(rng.uniform(0.0, config.close_m)) * door.normal_ned
                h = heading + math.radians(float(rng.uniform(-1, 1)) * config.jitter_deg)
                T = _camera_T(p, h)
                body = p - 0.1 * np.array([math.cos(h), math.sin(h), 0.0])
                if (
                    world.in_bounds(body)
                    and world.vehicle_collision(body, np.array([1.0, 0, 0, 0])) is None
                ):
                    break
            else:
                continue
            # The oracle's answer from T, computed once: the target pose and its numbers.
            T_next = expert_path(
                T, door, spacing_m=config.spacing_m, standoff_m=config.standoff_m
            ).waypoints[0]
            target = warp_params_between(T, T_next, door, world.door.wall_thickness_m)
            images.append(renderer.render(T)[0])
            next_images.append(renderer.render(T_next)[0])
            targets.append(target.to_array())
            cams.append(T)
        return {
            "images": np.stack(images).astype(np.uint8),
            "next_images": np.stack(next_images).astype(np.uint8),
            "targets": np.stack(targets).astype(np.float32),
            "T_ned_cam": np.stack(cams).astype(np.float32),
            "seeds": np.full(len(images), seed, dtype=np.int64),
            "K": spec.intrinsics.K.astype(np.float32),
        }
    finally:
        world.remove()


def _render_shard(args: tuple[int, DoorPosesConfig, str]) -> tuple[int, int]:
    first, config, path = args
    import pybullet as pb

    cid = pb.connect(pb.DIRECT)
    try:
        last = min(first + SHARD_SEEDS, config.seed_start + config.seeds)
        parts = [render_seed(s, config, cid) for s in range(first, last)]
    finally:
        pb.disconnect(physicsClientId=cid)
    merged = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "K"}
    merged["K"] = parts[0]["K"]
    tmp = path + ".tmp.npz"
    np.savez_compressed(tmp, **merged)  # type: ignore[arg-type]
    os.replace(tmp, path)
    return first, len(merged["seeds"])


def generate_door_poses(
    out: Path, config: DoorPosesConfig, jobs: int = 1, progress: Callable[[str], None] = print
) -> int:
    """Render the shards that are missing; returns the number of samples in the folder."""
    firsts = range(config.seed_start, config.seed_start + config.seeds, SHARD_SEEDS)
    return generate_shards(
        out, config.manifest(), firsts, _render_shard, config, jobs, progress,
        f"door-poses: {len(firsts)} shards of {SHARD_SEEDS} seeds",
    )  # fmt: skip
