"""Wrist views at sampled poses with the ``reach_warp`` foresight's targets:
``i2s-flight dataset reach-poses``.

The reach image-pair sets (:mod:`manipulation.dataset_reach`) hold the views along one
expert path per scene. A servoed arm is never exactly on that path and the ``reach_warp``
editor answers "where is the pre-grasp pose" from the view alone, so it learns from views
at poses spread around the paths a flight takes, each with the answer from there
(:class:`~i2s_flight.foresight.reach_geometry.ReachParams`: the pre-grasp pose in the
view's camera frame and the task's standoff).

Per world seed and task (every task of :data:`manipulation.tasks.TASKS` for each seed;
``np.random.default_rng([seed, POSE_STREAM, task index])``), in the simulated xArm:

1. The scene: ``XArmSim.reset(task, seed)`` (objects, textures, light, pre-grasp pose).
2. ``samples`` poses: a start drawn as the episode's own start is
   (:func:`~manipulation.start_pose.draw_start_pose`, 15-30 cm and up to 15 deg from the
   pre-grasp pose, target in view), a point on the straight path from it to the pre-grasp
   pose (a quarter in the first half, half in the second, a quarter in the last tenth,
   where the answer is "you are there"); for half of them the orientation is taken at
   another point of the path, drawn on its own (a servo arrives near the position still
   turned); then moved by up to 1 cm + 10 % of the distance left and turned by up to
   3 deg + 10 % of the angle left, as a servoed arm strays; a pose that loses the
   target's point from the image is drawn again.
3. For each: the wrist view (``size`` px), the seven target numbers, and the view one
   oracle step ahead (``step_m``/``step_rad`` along the straight path; for measuring
   subgoal quality); the overhead view once per scene.

Written in shards of ``SHARD_SEEDS`` seeds (``shards/NNNNNNN.npz``, atomic), so an
interrupted run resumes where it stopped; ``manifest.json`` records the arguments and a
rerun with other arguments is refused. ``--jobs`` worker processes, one simulator each.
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
from i2s_flight.datasets.poses import REACH_KIND, generate_shards, merge_reach_parts

GENERATOR_VERSION = 2
POSE_STREAM = 0x4EAC
SHARD_SEEDS = 20
_TRIES = 50


@dataclass(frozen=True)
class ReachPosesConfig:
    seeds: int = 400  # world seeds, from seed_start; every task for each
    seed_start: int = 0
    samples: int = 24  # poses per scene (seed x task)
    size: int = 64
    step_m: float = 0.1  # the oracle step of the "next view" (the reach missions' oracle)
    step_rad: float = 0.2
    vfov_deg: float = 60.0

    def __post_init__(self) -> None:
        if self.seeds < 1 or self.samples < 1:
            raise ValueError(
                f"reach-poses: need >= 1 seed and sample, got {self.seeds}, {self.samples}"
            )
        if not 16 <= self.size <= 512:
            raise ValueError(f"reach-poses: --size must be 16..512 px, got {self.size}")
        last = self.seed_start + self.seeds - 1
        if self.seed_start < 0:
            raise ValueError(f"reach-poses: --seed must be >= 0, got {self.seed_start}")
        if self.seed_start < EVAL_SEED_START <= last:
            raise ValueError(
                f"reach-poses: seeds {self.seed_start}..{last} straddle the held-out range "
                f">= {EVAL_SEED_START}; keep a set on one side"
            )

    @property
    def split(self) -> str:
        return "eval" if self.seed_start >= EVAL_SEED_START else "train"

    def manifest(self) -> dict[str, Any]:
        from manipulation.tasks import TASKS, get_task

        names = TASKS.names()
        return {
            "kind": REACH_KIND,
            "generator_version": GENERATOR_VERSION,
            "split": self.split,
            "tasks": names,
            "prompts": [get_task(t).prompt for t in names],
            **asdict(self),
        }


def _draw_pose(
    rng: np.random.Generator, sim: Any, goal: np.ndarray, view_point: np.ndarray, k: int
) -> np.ndarray | None:
    """Step 2 for sample ``k``: a pose near the straight path of a drawn start, or None."""
    from i2s_flight.foresight.reach_geometry import ReachParams
    from manipulation.poses import interpolate_pose, rotvec_to_matrix
    from manipulation.start_pose import draw_start_pose

    start = draw_start_pose(rng, goal, view_point)
    part = k % 4
    if part == 0:
        s = float(rng.uniform(0.0, 0.5))
    elif part == 3:
        s = float(rng.uniform(0.9, 1.0))
    else:
        s = float(rng.uniform(0.5, 1.0))
    # The orientation's progress is drawn on its own: a servo that follows imperfect
    # subgoals arrives near the pre-grasp position still turned by what its first views
    # could not tell apart from a shift, and the editor must see such views to correct them.
    s_rot = s if rng.uniform() < 0.5 else float(rng.uniform(0.0, 1.0))
    T = interpolate_pose(start, goal, s)
    T[:3, :3] = interpolate_pose(start, goal, s_rot)[:3, :3]
    left = ReachParams.between(T, goal, 0.0)
    r = (0.01 + 0.1 * left.distance_m) * float(rng.uniform()) ** (1 / 3)
    u = rng.standard_normal(3)
    T[:3, 3] += r * u / max(float(np.linalg.norm(u)), 1e-9)
    a = math.radians(3.0) + 0.1 * left.angle_rad
    w = rng.standard_normal(3)
    w *= a * float(rng.uniform()) / max(float(np.linalg.norm(w)), 1e-9)
    T[:3, :3] = T[:3, :3] @ rotvec_to_matrix(w)
    if T[2, 3] < 0.05 or not sim.cameras["wrist"].sees(T, view_point, 0.05):
        return None
    return T


def render_scene(
    sim: Any, task: str, task_index: int, seed: int, config: ReachPosesConfig
) -> dict[str, np.ndarray]:
    """Steps 1-3 for one scene on an open :class:`~manipulation.xarm_sim.XArmSim`."""
    from i2s_flight.foresight.reach_geometry import ReachParams

    world = sim.reset(task, seed)
    goal = sim.T_base_cam_goal
    view_point = np.asarray(world["view_point_m"], dtype=np.float64)
    standoff = float((goal[:3, :3].T @ (view_point - goal[:3, 3]))[2])
    rng = np.random.default_rng([seed, POSE_STREAM, task_index])
    wrist, nxt, targets, cams = [], [], [], []
    for k in range(config.samples):
        for _ in range(_TRIES):
            T = _draw_pose(rng, sim, goal, view_point, k)
            if T is not None:
                break
        else:
            continue
        params = ReachParams.between(T, goal, standoff)
        f = params.step_fraction(config.step_m, config.step_rad)
        T_next = T @ params.T_cur_next(f)
        wrist.append(sim.render_at(T, "wrist", with_depth=False).rgb)
        nxt.append(sim.render_at(T_next, "wrist", with_depth=False).rgb)
        targets.append(params.to_array())
        cams.append(T)
    n = len(wrist)
    return {
        "images": np.stack(wrist).astype(np.uint8),
        "next_images": np.stack(nxt).astype(np.uint8),
        "overhead": sim.render("overhead").rgb[None].astype(np.uint8),
        "scene_of": np.zeros(n, dtype=np.int64),  # into "overhead"; offset when merged
        "targets": np.stack(targets).astype(np.float32),
        "T_base_cam": np.stack(cams).astype(np.float32),
        "T_base_goal": goal[None].astype(np.float32),
        "seeds": np.full(n, seed, dtype=np.int64),
        "tasks": np.full(n, task_index, dtype=np.int64),
        "K": sim.cameras["wrist"].intrinsics.K.astype(np.float32),
    }


def _render_shard(args: tuple[int, ReachPosesConfig, str]) -> tuple[int, int]:
    from manipulation.tasks import TASKS
    from manipulation.xarm_sim import XArmSim

    first, config, path = args
    names = TASKS.names()
    last = min(first + SHARD_SEEDS, config.seed_start + config.seeds)
    sim = XArmSim(names[0], first, image_size=config.size, vfov_deg=config.vfov_deg)
    try:
        parts = [
            render_scene(sim, task, i, seed, config)
            for seed in range(first, last)
            for i, task in enumerate(names)
        ]
    finally:
        sim.close()
    merged = merge_reach_parts(parts)
    tmp = path + ".tmp.npz"
    np.savez_compressed(tmp, **merged)  # type: ignore[arg-type]
    os.replace(tmp, path)
    return first, len(merged["seeds"])


def generate_reach_poses(
    out: Path, config: ReachPosesConfig, jobs: int = 1, progress: Callable[[str], None] = print
) -> int:
    """Render the shards that are missing; returns the number of samples in the folder."""
    firsts = range(config.seed_start, config.seed_start + config.seeds, SHARD_SEEDS)
    return generate_shards(
        out, config.manifest(), firsts, _render_shard, config, jobs, progress,
        f"reach-poses: {len(firsts)} shards of {SHARD_SEEDS} seeds x 5 tasks",
    )  # fmt: skip
