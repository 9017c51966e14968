"""``i2s-flight eval door``: every method on the same held-out door scenes.

1. Validate the methods, the seeds and the base mission; write one mission file per
   method (``OUT/missions/<method>.yaml``: the base mission with that method's
   foresight and controller) and ``OUT/eval.json`` (what this folder evaluates; a
   rerun with other settings is refused, naming what differs).
2. Fly every (method, seed) episode not yet recorded, ``--jobs`` at a time, each in
   its own ``i2s-flight mission`` process with its own embedded SITL in deterministic
   lockstep (``--deterministic``: the flight runs on the simulator's frames, so a rerun
   of the same seeds flies the same flights, whatever the machine's load).
3. Write the table, the JSON of every episode and the plots (:mod:`.report`).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from evaluation.episodes import (
    DEFAULT_EPISODE_TIMEOUT_S,
    EpisodeRecord,
    read_record,
    record_path,
    run_episode,
    write_record,
)
from evaluation.folder import check_folder, reuse_finished
from evaluation.methods import Method
from evaluation.pool import Job, run_jobs

log = logging.getLogger(__name__)

SHIPPED_DOOR_MISSION = (
    Path(__file__).resolve().parents[1] / "mission_skills/missions/door_cross.yaml"
)


@dataclass
class EvalConfig:
    seeds: list[int]
    methods: list[Method]
    out: Path
    mission: Path = SHIPPED_DOOR_MISSION
    size: int | None = None  # camera width = height override (the shipped mission: 256)
    jobs: int = 1
    episode_timeout_s: float = DEFAULT_EPISODE_TIMEOUT_S
    reuse: list[Path] = field(default_factory=list)  # results folders to take episodes from
    deterministic: bool = True  # mission --deterministic (False: lockstep, wall-clock app)
    world: str = "door"  # the embedded SITL's scene: door (paper difficulty) or door-easy
    # Where episodes run: "local" (--jobs processes here) or "ray" (Ray tasks; ``address``
    # None starts a local Ray instance of --jobs CPUs, else joins that cluster). Not part
    # of the folder's identity: deterministic episodes fly the same wherever they run.
    executor: str = "local"
    address: str | None = None
    # The scene of the per-episode plots (None: the first seed): its episodes keep their
    # flight recording (flight.rrd, linked from the plots); the others fly --no-record,
    # so a 50-episode evaluation does not write a gigabyte of camera frames.
    plot_seed: int | None = None

    def identity(self) -> dict[str, Any]:
        """What must match for a rerun to resume this folder (seeds may grow)."""
        return {
            "task": "door",
            "mission": str(self.mission.resolve()),
            "mission_text": self.mission.read_text(encoding="utf-8"),
            "size": self.size,
            "clock": "frames" if self.deterministic else "wall",
            "world": self.world,
            "methods": {m.key: m.spec for m in self.methods},
        }


def method_mission(
    base: dict[str, Any], m: Method, size: int | None, keep_base_options: bool = False
) -> dict[str, Any]:
    """The base mission (as parsed YAML) flown with method ``m``. ``keep_base_options``:
    when the method's foresight backend is the base's, start from the base's options
    (the reach missions tune their oracle's step sizes)."""
    data = json.loads(json.dumps(base))  # a deep copy of plain data
    if size is not None:
        data.setdefault("camera", {})["width"] = size
        data["camera"]["height"] = size
    steps = data.get("steps") or []
    servo = [
        i for i, s in enumerate(steps) if isinstance(s, dict) and s.get("skill") == "imagine_servo"
    ]
    if not servo:
        raise ValueError("the base mission has no imagine_servo step to evaluate")
    if m.skill is not None:
        i = servo[0]
        steps[i] = {"skill": m.skill, **m.skill_options}
        # align takes the foresight's last steps: a policy with its own skill has none
        data["steps"] = steps = [
            s for s in steps if not (isinstance(s, dict) and s.get("skill") == "align")
        ]
    else:
        options = dict(m.foresight_options)
        old = data.get("foresight") or {}
        if keep_base_options and old.get("backend") == m.foresight:
            options = {**(old.get("options") or {}), **options}
        data["foresight"] = {"backend": m.foresight, "options": options}
        for i in servo:
            if m.controller:
                if steps[i].get("controller", m.controller) != m.controller:
                    # as `i2s-flight mission --controller`: the options belong to the old one
                    steps[i].pop("controller_options", None)
                steps[i]["controller"] = m.controller
    data["name"] = f"{data.get('name', 'mission')}_{m.key}".replace("-", "_").replace(".", "_")
    return data


def write_missions(cfg: EvalConfig) -> dict[str, Path]:
    base = yaml.safe_load(cfg.mission.read_text(encoding="utf-8"))
    if not isinstance(base, dict):
        raise ValueError(f"{cfg.mission}: not a mission (expected a mapping)")
    folder = cfg.out / "missions"
    folder.mkdir(parents=True, exist_ok=True)
    paths = {}
    for m in cfg.methods:
        p = folder / f"{m.key}.yaml"
        # The base mission's options of the same backend stay (the shipped warp editor's
        # arrival and step_scale): a method's model is flown as the mission flies it.
        mission = method_mission(base, m, cfg.size, keep_base_options=True)
        p.write_text(yaml.safe_dump(mission, sort_keys=False))
        paths[m.key] = p
    return paths


def _reuse(cfg: EvalConfig) -> int:
    """Copy finished episodes of the same mission, size and method spec from other folders."""

    def pairs(folder: Path, theirs: dict[str, Any]) -> Iterator[tuple[Path, Path]]:
        for m in cfg.methods:
            if theirs.get("methods", {}).get(m.key) == m.spec:
                for s in cfg.seeds:
                    yield record_path(folder, m.key, s), record_path(cfg.out, m.key, s)

    return reuse_finished(
        cfg.reuse,
        cfg.identity(),
        ("task", "mission_text", "size", "clock", "world"),
        pairs,
        lambda p: read_record(p) is not None,
    )


def run_eval(cfg: EvalConfig, progress: Callable[[str], None] = print) -> list[EpisodeRecord]:
    """Fly what is missing and return every record of (methods x seeds), in order."""
    if cfg.jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {cfg.jobs}")
    if cfg.executor not in ("local", "ray"):
        raise ValueError(f"--executor: expected local or ray, got {cfg.executor!r}")
    if cfg.address is not None and cfg.executor != "ray":
        raise ValueError("--address: only with --executor ray (the Ray cluster to join)")
    check_folder(cfg.out, cfg.identity())
    missions = write_missions(cfg)
    reused = _reuse(cfg)
    todo = [
        (m, s)
        for s in cfg.seeds
        for m in cfg.methods
        if read_record(record_path(cfg.out, m.key, s)) is None
    ]
    if reused:
        progress(f"reused {reused} finished episode(s) from {', '.join(map(str, cfg.reuse))}")
    total = len(cfg.seeds) * len(cfg.methods)
    progress(
        f"eval door ({cfg.world} world): {len(cfg.methods)} methods x {len(cfg.seeds)} seeds = {total} episodes, "
        f"{total - len(todo)} already done, {len(todo)} to fly with {cfg.jobs} job(s) -> {cfg.out}"
    )

    plotted = cfg.plot_seed if cfg.plot_seed is not None else min(cfg.seeds, default=None)

    def job(m: Method, s: int) -> Job[EpisodeRecord]:
        return Job(
            label=f"{m.key} seed {s}",
            run=lambda _slot: run_episode(
                missions[m.key],
                m.key,
                s,
                cfg.out,
                cfg.episode_timeout_s,
                cfg.deterministic,
                world=cfg.world,
                record=s == plotted,
            ),
            failed=lambda err: EpisodeRecord(m.key, s, False, "crashed", None, error=err),
        )

    jobs = [job(m, s) for m, s in todo]
    save = lambda r: write_record(cfg.out, r)  # noqa: E731
    if cfg.executor == "ray" and jobs:
        from evaluation.ray_executor import RayExecutor

        ray = RayExecutor(cfg.address, num_cpus=cfg.jobs)
        try:
            workers = cfg.jobs if cfg.address is None else max(cfg.jobs, ray.cluster_cpus)
            progress(
                f"on Ray ({cfg.address or 'a local instance'}): {workers} episode(s) at a time"
            )
            run_jobs(jobs, workers, save, progress, executor=ray)
        finally:
            ray.shutdown()
    else:
        run_jobs(jobs, cfg.jobs, save, progress)
    records = []
    for s in cfg.seeds:
        for m in cfg.methods:
            found = read_record(record_path(cfg.out, m.key, s))
            assert found is not None, (m.key, s)
            records.append(found)
    return records
