"""Reach sequences for the foresight model: the expert's wrist-camera path from a seeded
start pose to a task's pre-grasp pose, with the overhead view beside it, rendered in
the simulated xArm (:class:`manipulation.xarm_sim.XArmSim`).

One episode, from its seed (``seed_start + index``; seeds >= ``EVAL_SEED_START`` are
held out for evaluation, and their worlds also draw textures from a held-out pool):

1. Task: ``config.task``, or with ``task="all"`` the registered tasks in turn
   (episode ``i`` gets ``TASKS.names()[i % 5]``); the prompt is the task's.
2. World: ``XArmSim.reset(task, seed)``: objects, textures, light and the start pose
   (15-30 cm and up to 15 deg from the pre-grasp pose, reachable, collision-free along
   the way, target in view) all come from the seed.
3. Frames: ``frames`` wrist-camera poses evenly spaced along the expert path
   (:class:`~manipulation.expert.ExpertPath`: position lerp, orientation slerp), frame 0
   the start and the last one the pre-grasp pose, rendered with ``render_at`` (the arm
   is invisible to the cameras); the overhead view (fixed camera, static scene) is the
   same image at every frame.
4. Written atomically (:func:`~i2s_flight.datasets.format.write_episode`): views
   ``wrist`` (main) and ``overhead``; ``info`` keeps every frame's ``T_base_cam`` and the
   world description.

:func:`generate_reach_dataset` renders the missing episodes in this process (one
PyBullet client, reset per episode), with a progress bar; run it again on the same
folder and arguments to resume. Needs PyBullet (imported when called).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from i2s_flight.datasets.format import EVAL_SEED_START, DatasetWriter, Manifest, write_episode
from i2s_flight.datasets.generate import GenerateReport, ProgressBar, sigterm_as_interrupt

log = logging.getLogger(__name__)

# The generator's name in every manifest (a resume compares it): kept as the datasets on
# disk record it, from before this module moved here.
GENERATOR = "i2s_flight.datasets.reach"
# Bump when a change here or in the simulated arm alters the images or poses of a seed.
GENERATOR_VERSION = 1
MAIN_VIEW = "wrist"
AUX_VIEW = "overhead"
ALL_TASKS = "all"


def task_names() -> list[str]:
    from manipulation.tasks import TASKS

    return TASKS.names()


@dataclass(frozen=True)
class ReachDatasetConfig:
    """Arguments of a reach dataset. ``task``: a task name or ``"all"``; ``seed``: world
    seed of episode 0 (default 0 for ``split="train"``, ``EVAL_SEED_START`` for eval)."""

    task: str = ALL_TASKS
    episodes: int = 500
    frames: int = 9
    size: int = 128
    seed: int | None = None
    split: str = "train"
    vfov_deg: float = 60.0

    def __post_init__(self) -> None:
        known = task_names()
        if self.task != ALL_TASKS and self.task not in known:
            raise ValueError(
                f"ReachDatasetConfig.task: {self.task!r} is not a task; known: "
                f"{', '.join(known)} (or {ALL_TASKS!r})"
            )
        if self.split not in ("train", "eval"):
            raise ValueError(f"ReachDatasetConfig.split: 'train' or 'eval', got {self.split!r}")
        if self.episodes < 1:
            raise ValueError(f"ReachDatasetConfig.episodes: need >= 1, got {self.episodes}")
        if not 2 <= self.frames <= 100:
            raise ValueError(f"ReachDatasetConfig.frames: need 2..100, got {self.frames}")
        if not 16 <= self.size <= 1024:
            raise ValueError(f"ReachDatasetConfig.size: need 16..1024 px, got {self.size}")
        lo, hi = self.seed_start, self.seed_start + self.episodes - 1
        if lo < 0:
            raise ValueError(f"ReachDatasetConfig.seed: need >= 0, got {lo}")
        if self.split == "train" and hi >= EVAL_SEED_START:
            raise ValueError(
                f"ReachDatasetConfig: training seeds {lo}..{hi} reach the held-out range "
                f">= {EVAL_SEED_START}; lower --seed or use --split eval"
            )
        if self.split == "eval" and lo < EVAL_SEED_START:
            raise ValueError(
                f"ReachDatasetConfig: evaluation seeds must be >= {EVAL_SEED_START}, got {lo}"
            )

    @property
    def seed_start(self) -> int:
        if self.seed is not None:
            return int(self.seed)
        return 0 if self.split == "train" else EVAL_SEED_START

    @property
    def tasks(self) -> tuple[str, ...]:
        return tuple(task_names()) if self.task == ALL_TASKS else (self.task,)

    def task_of(self, episode: int) -> str:
        return self.tasks[int(episode) % len(self.tasks)]

    def manifest(self) -> Manifest:
        from manipulation.tasks import get_task
        from sitl.textures import TEXTURE_VERSION

        args: dict[str, Any] = asdict(self)
        for key in ("episodes", "frames", "size", "seed", "split"):
            args.pop(key)  # these live in the manifest's own fields
        args.update(
            tasks=list(self.tasks),
            generator_version=GENERATOR_VERSION,
            texture_version=TEXTURE_VERSION,
        )
        prompts = tuple(dict.fromkeys(get_task(t).prompt for t in self.tasks))
        return Manifest(
            kind="reach",
            prompts=prompts,
            frames_per_episode=self.frames,
            episodes=self.episodes,
            seed_start=self.seed_start,
            width=self.size,
            height=self.size,
            views=(MAIN_VIEW, AUX_VIEW),
            generator=GENERATOR,
            generator_args=args,
        )


@dataclass(frozen=True)
class ReachEpisode:
    """One rendered episode: ``wrist[k]`` is the view at ``T_base_cam[k]``."""

    seed: int
    task: str
    prompt: str
    wrist: tuple[np.ndarray, ...]
    overhead: tuple[np.ndarray, ...]
    T_base_cam: tuple[np.ndarray, ...]
    world: dict[str, Any]

    def info(self) -> dict[str, Any]:
        """The generator's record in episode.json."""
        return {
            "task": self.task,
            "T_base_cam": [T.tolist() for T in self.T_base_cam],
            "world": self.world,
        }


def render_reach_episode(sim: Any, task: str, seed: int, frames: int) -> ReachEpisode:
    """Steps 2-3 of the module docstring on an open :class:`XArmSim`."""
    world = sim.reset(task, seed)
    poses = sim.expert_path().poses(frames)
    wrist = tuple(sim.render_at(T, "wrist", with_depth=False).rgb for T in poses)
    overhead = sim.render("overhead").rgb
    return ReachEpisode(
        seed=seed,
        task=task,
        prompt=str(world["prompt"]),
        wrist=wrist,
        overhead=(overhead,) * frames,
        T_base_cam=tuple(poses),
        world=world,
    )


def generate_reach_dataset(
    out: Path | str,
    config: ReachDatasetConfig,
    *,
    progress: bool = True,
    stop_after: int | None = None,
    on_episode: Callable[[int], None] | None = None,
) -> GenerateReport:
    """Write (or resume) a reach dataset in ``out`` (module docstring).

    ``stop_after``: write at most this many new episodes, then return without finishing.
    ``on_episode(index)`` is called after each episode is written. Raises DatasetError
    if ``out`` holds something else (another dataset's arguments, damaged episodes,
    files that are not a dataset).
    """
    from manipulation.xarm_sim import XArmSim

    t0 = time.perf_counter()
    root = Path(out)
    # 1. Open (or resume) the folder and see what is left to do.
    with DatasetWriter(root, config.manifest()) as writer:
        manifest = writer.manifest
        done = writer.done()
        todo = [i for i in range(manifest.episodes) if i not in done]
        if stop_after is not None:
            todo = todo[: max(0, stop_after)]
        log.info(
            "dataset %s: %d episodes, %d already there, %d to render",
            root,
            manifest.episodes,
            len(done),
            len(todo),
        )
        generated: list[int] = []
        # 2. Render what is missing, one simulator reset per episode.
        with (
            sigterm_as_interrupt(),
            ProgressBar(progress, manifest.episodes, len(done), "reach episodes") as advance,
        ):
            sim = None
            try:
                for i in todo:
                    seed, task = manifest.seed_of(i), config.task_of(i)
                    if sim is None:
                        sim = XArmSim(task, seed, image_size=config.size, vfov_deg=config.vfov_deg)
                    ep = render_reach_episode(sim, task, seed, config.frames)
                    images = {MAIN_VIEW: ep.wrist, AUX_VIEW: ep.overhead}
                    write_episode(root, manifest, i, images, prompt=ep.prompt, info=ep.info())
                    generated.append(i)
                    if on_episode is not None:
                        on_episode(i)
                    advance()
            finally:
                if sim is not None:
                    sim.close()
        # 3. Finish when every episode is there.
        if len(done) + len(generated) == manifest.episodes:
            manifest = writer.finish()
    return GenerateReport(
        root=root,
        manifest=manifest,
        generated=tuple(sorted(generated)),
        skipped=tuple(sorted(done)),
        seconds=time.perf_counter() - t0,
    )
