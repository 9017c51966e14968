"""Door-crossing sequences for the foresight model (the paper's data: 720 sequences x 9
frames, prompt "cross the door"), rendered in the SITL shim's ``door`` world.

One episode, from its seed (``seed_start + index``; seeds >= ``EVAL_SEED_START`` are
held out for evaluation):

1. World: ``build_world(config.world, seed, client)`` (default ``door``): room and door
   sizes, wall, floor and ceiling textures, furniture, the light and, in ``door``, the
   vehicle's start pose all come from the seed.
2. Start pose, from ``np.random.default_rng([seed, START_STREAM])``: in a world that
   draws its own start (``door``: ``World.meta["start"]``), the mission's camera at the
   spawn, with the spawn's heading, ``height_m`` above the floor, so that a training
   sequence starts where a flight on the same seed would; in ``door-easy``, the camera
   ``distance_m`` before the wall plane, at most ``lateral_frac * distance`` to either
   side of the door centre, looking at the door centre give or take ``yaw_offset_deg``.
   No roll, the mount's pitch. Drawn again (up to 100 times) while the vehicle would
   leave the room or touch something anywhere along the path.
3. Path: the oracle's :func:`~i2s_flight.foresight.oracle.expert_path` to ``standoff_m``
   in front of the door, then straight along the door normal THROUGH the opening to
   ``past_wall_m`` beyond the wall's far face.
4. Frames: ``frames`` camera poses evenly spaced in arc length from the start (frame 0)
   to the end (the last frame, past the wall), rendered at ``size`` x ``size``.
5. Written atomically (:func:`~i2s_flight.datasets.format.write_episode`), with the
   poses and the world description in ``episode.json["info"]``.

:func:`generate_door_dataset` runs the episodes that are missing, in this process or in
``jobs`` worker processes (one PyBullet DIRECT client each, reused for its episodes; a
worker is replaced after ``EPISODES_PER_WORKER`` because PyBullet never frees loaded
textures), with a progress bar; run it again on the same folder and arguments to resume.
"""

from __future__ import annotations

import logging
import math
import os
import signal
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

from i2s_flight.datasets.format import (
    EVAL_SEED_START,
    DatasetWriter,
    Manifest,
    write_episode,
)
from i2s_flight.datasets.generate import GenerateReport, ProgressBar, sigterm_as_interrupt
from i2s_flight.foresight.oracle import (
    DoorGeometry,
    camera_heading_elevation,
    camera_rotation,
    expert_path,
)
from i2s_flight.frames import CameraMount, invert_transform, make_transform, matrix_to_quat

log = logging.getLogger(__name__)

# The generator's name in every manifest (a resume compares it): kept as the datasets on
# disk record it, from before this module moved here.
GENERATOR = "i2s_flight.datasets.door"
# Bump when a change here alters the images or poses of a seed: resuming then refuses.
GENERATOR_VERSION = 2  # 2: the paper-difficulty ``door`` world and its drawn start
DOOR_PROMPT = "cross the door"
MAIN_VIEW = "front"
START_STREAM = 0xD00E  # rng stream of the start pose, apart from the world's streams
_START_TRIES = 100
_CHECK_STEP_M = 0.1  # collision checks along the path this often
_ROOM_MARGIN_M = 0.35  # start at least this far from the near room's walls
# Episodes a process renders before it is replaced (see _run_pool).
EPISODES_PER_WORKER = 50


@dataclass(frozen=True)
class DoorDatasetConfig:
    """Arguments of a door dataset. ``seed``: world seed of episode 0 (default 0 for
    ``split="train"``, ``EVAL_SEED_START`` for ``"eval"``)."""

    episodes: int = 720
    frames: int = 9
    size: int = 256
    seed: int | None = None
    split: str = "train"
    prompt: str = DOOR_PROMPT
    world: str = "door"
    vfov_deg: float = 60.0
    camera_pitch_up_deg: float = 0.0
    standoff_m: float = 1.0
    past_wall_m: float = 0.4
    distance_m: tuple[float, float] = (1.8, 4.5)
    height_m: tuple[float, float] = (0.8, 1.6)
    lateral_frac: float = 0.45
    yaw_offset_deg: float = 20.0
    camera_offset_frd_m: tuple[float, float, float] = field(default=(0.1, 0.0, 0.0))

    def __post_init__(self) -> None:
        if self.world not in ("door", "door-easy"):
            raise ValueError(f"DoorDatasetConfig.world: 'door' or 'door-easy', got {self.world!r}")
        if self.split not in ("train", "eval"):
            raise ValueError(f"DoorDatasetConfig.split: 'train' or 'eval', got {self.split!r}")
        if self.episodes < 1:
            raise ValueError(f"DoorDatasetConfig.episodes: need >= 1, got {self.episodes}")
        if not 2 <= self.frames <= 100:
            raise ValueError(f"DoorDatasetConfig.frames: need 2..100, got {self.frames}")
        if not 8 <= self.size <= 2048:
            raise ValueError(f"DoorDatasetConfig.size: need 8..2048 px, got {self.size}")
        lo, hi = self.seed_start, self.seed_start + self.episodes - 1
        if self.split == "train" and hi >= EVAL_SEED_START:
            raise ValueError(
                f"DoorDatasetConfig: training seeds {lo}..{hi} reach the held-out range "
                f">= {EVAL_SEED_START}; lower --seed or use --split eval"
            )
        if self.split == "eval" and lo < EVAL_SEED_START:
            raise ValueError(
                f"DoorDatasetConfig: evaluation seeds must be >= {EVAL_SEED_START}, got {lo}"
            )
        for name in ("distance_m", "height_m"):
            a, b = getattr(self, name)
            if not 0 < a <= b:
                raise ValueError(f"DoorDatasetConfig.{name}: need 0 < min <= max, got {(a, b)}")
        if self.distance_m[0] < self.standoff_m + 0.3:
            raise ValueError(
                f"DoorDatasetConfig.distance_m: min {self.distance_m[0]} m must exceed "
                f"standoff_m + 0.3 = {self.standoff_m + 0.3} m"
            )

    @property
    def seed_start(self) -> int:
        if self.seed is not None:
            return int(self.seed)
        return 0 if self.split == "train" else EVAL_SEED_START

    @property
    def mount(self) -> CameraMount:
        return CameraMount(
            pitch_up_deg=self.camera_pitch_up_deg, offset_frd_m=self.camera_offset_frd_m
        )

    def manifest(self) -> Manifest:
        args = asdict(self)
        for key in ("episodes", "frames", "size", "seed", "split", "prompt"):
            args.pop(key)  # these live in the manifest's own fields
        from sitl.textures import TEXTURE_VERSION

        args.update(generator_version=GENERATOR_VERSION, texture_version=TEXTURE_VERSION)
        return Manifest(
            kind="door",
            prompts=(self.prompt,),
            frames_per_episode=self.frames,
            episodes=self.episodes,
            seed_start=self.seed_start,
            width=self.size,
            height=self.size,
            views=(MAIN_VIEW,),
            generator=GENERATOR,
            generator_args=args,
        )


@dataclass(frozen=True)
class DoorPath:
    """The camera path of one episode: the oracle's expert path, then straight through.
    ``pose(s)`` gives ``T_ned_cam`` at arc length ``s`` (metres from the start)."""

    T_start_ned_cam: np.ndarray
    curve_ned_m: np.ndarray
    curve_s_m: np.ndarray
    heading_s_m: np.ndarray
    heading_rad: np.ndarray
    elevation_rad: float
    normal_ned: np.ndarray
    approach_length_m: float  # the expert path's part
    length_m: float  # the whole, to past_wall_m beyond the wall

    def pose(self, s_m: float) -> np.ndarray:
        s = float(np.clip(s_m, 0.0, self.length_m))
        if s <= self.approach_length_m:
            p = np.array([np.interp(s, self.curve_s_m, self.curve_ned_m[:, k]) for k in range(3)])
            heading = float(np.interp(s, self.heading_s_m, self.heading_rad))
        else:
            p = self.curve_ned_m[-1] + (s - self.approach_length_m) * self.normal_ned
            heading = float(self.heading_rad[-1])
        return make_transform(camera_rotation(heading, self.elevation_rad), p)


def door_path(
    T_start_ned_cam: np.ndarray,
    door: DoorGeometry,
    wall_thickness_m: float,
    config: DoorDatasetConfig,
) -> DoorPath:
    """Step 3 of the module docstring."""
    ep = expert_path(T_start_ned_cam, door, spacing_m=0.05, standoff_m=config.standoff_m)
    heading0, elevation = camera_heading_elevation(np.asarray(T_start_ned_cam)[:3, :3])
    headings = [heading0] + [camera_heading_elevation(T[:3, :3])[0] for T in ep.waypoints]
    n = door.normal_ned
    end_along = float(door.center_ned_m @ n) + wall_thickness_m / 2.0 + config.past_wall_m
    through = end_along - float(ep.curve_ned_m[-1] @ n)
    return DoorPath(
        T_start_ned_cam=np.asarray(T_start_ned_cam, dtype=np.float64),
        curve_ned_m=ep.curve_ned_m,
        curve_s_m=ep.curve_s_m,
        heading_s_m=np.concatenate([[0.0], ep.s_m]),
        heading_rad=np.unwrap(np.array(headings)),
        elevation_rad=elevation,
        normal_ned=n,
        approach_length_m=ep.length_m,
        length_m=ep.length_m + through,
    )


def _start_pose(
    rng: np.random.Generator, world: Any, door: DoorGeometry, config: DoorDatasetConfig
) -> np.ndarray:
    """One draw of step 2 (not yet checked for collisions)."""
    pitch = math.radians(config.camera_pitch_up_deg)
    if "start" in world.meta:  # the world drew the start: the spawn, at a flying height
        height = float(rng.uniform(*config.height_m))
        yaw = float(world.spawn_yaw_rad)
        cy, sy = math.cos(yaw), math.sin(yaw)
        R_ned_body = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])  # level FRD
        p_body = np.asarray(world.spawn_p_ned_m, dtype=np.float64) + np.array([0, 0, -height])
        p_cam = p_body + R_ned_body @ np.asarray(config.camera_offset_frd_m, dtype=np.float64)
        return make_transform(camera_rotation(yaw, pitch), p_cam)
    n, lat, c = door.normal_ned, door.lateral_ned, door.center_ned_m
    lo, hi = world.bounds_min_ned_m, world.bounds_max_ned_m
    # The room is axis-aligned and the door faces north in the shim, so the near room's
    # depth before the wall is (c - lo) . n and its width lies along y.
    room_depth = float((c - lo) @ n) - _ROOM_MARGIN_M
    d_hi = min(config.distance_m[1], room_depth)
    d = float(rng.uniform(config.distance_m[0], max(config.distance_m[0], d_hi)))
    y_lo = max(-config.lateral_frac * d, float(lo[1] - c[1]) + _ROOM_MARGIN_M)
    y_hi = min(config.lateral_frac * d, float(hi[1] - c[1]) - _ROOM_MARGIN_M)
    y = float(rng.uniform(y_lo, y_hi))
    height = float(rng.uniform(*config.height_m))
    p = c - d * n + y * lat
    p[2] = -height
    to_door = c - p
    bearing = math.atan2(to_door[1], to_door[0])
    yaw = bearing + math.radians(float(rng.uniform(-1.0, 1.0)) * config.yaw_offset_deg)
    return make_transform(camera_rotation(yaw, pitch), p)


def _path_clear(world: Any, path: DoorPath, T_cam_body: np.ndarray) -> bool:
    """The vehicle stays in the world's bounds and touches nothing along the path."""
    count = max(2, math.ceil(path.length_m / _CHECK_STEP_M) + 1)
    for s in np.linspace(0.0, path.length_m, count):
        T_body = path.pose(float(s)) @ T_cam_body
        p = T_body[:3, 3]
        if not world.in_bounds(p) or world.vehicle_collision(p, matrix_to_quat(T_body[:3, :3])):
            return False
    return True


@dataclass(frozen=True)
class DoorEpisode:
    """One rendered episode: ``images[k]`` is the view at ``T_ned_cam[k]``."""

    seed: int
    images: tuple[np.ndarray, ...]
    T_ned_cam: tuple[np.ndarray, ...]
    s_m: np.ndarray
    path: DoorPath
    world: dict[str, Any]
    tries: int

    def info(self) -> dict[str, Any]:
        """The generator's record in episode.json."""
        wall_x = float(np.asarray(self.world["door"]["center_ned_m"]) @ self.path.normal_ned)
        along = [float(T[:3, 3] @ self.path.normal_ned) for T in self.T_ned_cam]
        past = [k for k, a in enumerate(along) if a > wall_x]
        return {
            "T_ned_cam": [T.tolist() for T in self.T_ned_cam],
            "s_m": self.s_m.tolist(),
            "path_length_m": self.path.length_m,
            "approach_length_m": self.path.approach_length_m,
            "first_frame_past_wall": past[0] if past else None,
            "start_tries": self.tries,
            "world": self.world,
        }


def render_door_episode(seed: int, config: DoorDatasetConfig, client_id: int) -> DoorEpisode:
    """Steps 1-4 of the module docstring on an open PyBullet client (reset first)."""
    from sitl.camera import CameraRenderer, CameraSpec
    from sitl.world import build_world

    # 1. World.
    world = build_world(config.world, seed, client_id)
    try:
        if world.door is None:
            raise RuntimeError(f"door world seed {seed} has no door")
        door = DoorGeometry.from_json(world.door.to_json())
        # 2.-3. A start pose whose whole path is clear.
        rng = np.random.default_rng([seed, START_STREAM])
        T_cam_body = invert_transform(config.mount.T_body_cam)
        tries = 0
        while True:
            tries += 1
            T0 = _start_pose(rng, world, door, config)
            path = door_path(T0, door, world.door.wall_thickness_m, config)
            if _path_clear(world, path, T_cam_body):
                break
            if tries == _START_TRIES:
                raise RuntimeError(
                    f"door world seed {seed}: no collision-free start in {_START_TRIES} tries"
                )
        # 4. Frames evenly spaced in arc length, start to end.
        s = np.linspace(0.0, path.length_m, config.frames)
        poses = tuple(path.pose(float(v)) for v in s)
        spec = CameraSpec(
            name=MAIN_VIEW,
            width=config.size,
            height=config.size,
            vfov_deg=config.vfov_deg,
            mount=config.mount,
        )
        renderer = CameraRenderer(world, spec)
        images = tuple(renderer.render(T)[0] for T in poses)
        return DoorEpisode(
            seed=seed,
            images=images,
            T_ned_cam=poses,
            s_m=s,
            path=path,
            world=world.to_json(),
            tries=tries,
        )
    finally:
        world.remove()


# ---------------------------------------------------------------------------- the run


_worker_client: int | None = None


def _connect() -> int:
    import pybullet as pb

    return int(pb.connect(pb.DIRECT))


def _worker_init() -> None:
    """One PyBullet client per worker. Ctrl-C is the parent's to handle (it lets the
    episodes in flight finish, then stops the pool); a worker whose parent is gone (killed
    without cleanup) exits by itself within a second."""
    global _worker_client
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    parent = os.getppid()

    def watch_parent() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(3)

    threading.Thread(target=watch_parent, name="parent-watch", daemon=True).start()
    _worker_client = _connect()


def _episode_job(
    root: str, manifest: Manifest, config: DoorDatasetConfig, index: int, client_id: int | None
) -> int:
    """Render and write one episode (in a worker, on its own client)."""
    cid = _worker_client if client_id is None else client_id
    assert cid is not None, "worker client not initialised"
    ep = render_door_episode(manifest.seed_of(index), config, cid)
    write_episode(
        root, manifest, index, {MAIN_VIEW: ep.images}, prompt=config.prompt, info=ep.info()
    )
    return index


def generate_door_dataset(
    out: Path | str,
    config: DoorDatasetConfig,
    *,
    jobs: int = 1,
    progress: bool = True,
    stop_after: int | None = None,
    on_episode: Callable[[int], None] | None = None,
) -> GenerateReport:
    """Write (or resume) a door dataset in ``out`` (module docstring).

    ``jobs``: worker processes (1: this process). ``stop_after``: write at most this many
    new episodes, then return without finishing (chunked runs; run again to go on).
    ``on_episode(index)`` is called after each episode is written. Raises DatasetError
    if ``out`` holds something else: another dataset's arguments, damaged episodes,
    files that are not a dataset.
    """
    if jobs < 1:
        raise ValueError(f"generate_door_dataset: jobs must be >= 1, got {jobs}")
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

        def finished(index: int) -> None:
            generated.append(index)
            if on_episode is not None:
                on_episode(index)

        # 2. Render what is missing (SIGTERM stops it like Ctrl-C).
        with sigterm_as_interrupt(), ProgressBar(progress, manifest.episodes, len(done)) as advance:
            if jobs == 1 and len(todo) <= EPISODES_PER_WORKER:
                cid = _connect()
                try:
                    for i in todo:
                        finished(_episode_job(str(root), manifest, config, i, cid))
                        advance()
                finally:
                    import pybullet as pb

                    pb.disconnect(physicsClientId=cid)
            else:
                _run_pool(str(root), manifest, config, todo, jobs, finished, advance)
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


def _run_pool(
    root: str,
    manifest: Manifest,
    config: DoorDatasetConfig,
    todo: list[int],
    jobs: int,
    finished: Callable[[int], None],
    advance: Callable[[], None],
) -> None:
    """Render ``todo`` in ``jobs`` worker processes, each replaced after
    ``EPISODES_PER_WORKER`` episodes: PyBullet keeps every texture it ever loaded until
    its process exits (about 2-4 MB per new world), so a long-lived worker would grow
    by gigabytes over 720 episodes."""
    chunk = jobs * EPISODES_PER_WORKER
    for start in range(0, len(todo), chunk):
        part = todo[start : start + chunk]
        # "spawn": workers start clean (no inherited PyBullet state or progress threads).
        pool = ProcessPoolExecutor(
            max_workers=min(jobs, len(part)),
            mp_context=get_context("spawn"),
            initializer=_worker_init,
        )
        pending: set[Future[int]] = set()
        queue = list(reversed(part))
        try:
            while queue or pending:
                # A few episodes in flight per worker, so an interrupt loses little work.
                while queue and len(pending) < 2 * jobs:
                    job = (root, manifest, config, queue.pop(), None)
                    pending.add(pool.submit(_episode_job, *job))
                ready, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in ready:
                    finished(fut.result())
                    advance()
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
