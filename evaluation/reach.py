"""``i2s-flight eval reach``: every method on the same held-out scenes of every reach task.

1. Validate the tasks, methods and seeds; write one mission per (task, method)
   (``OUT/missions/<task>/<method>.yaml``: the shipped ``reach_<task>.yaml`` with that
   method's foresight and controller) and ``OUT/eval.json`` (a rerun with other
   settings is refused, naming what differs; methods and tasks may be added).
2. Run every (method, task, seed) episode not yet recorded, ``--jobs`` at a time, each
   in its own ``i2s-flight mission`` process that starts its own simulated arm agent on
   a port range of its worker's own (:mod:`.ports`).
3. Write the table, the JSON of every episode and the plot (:mod:`.reach_report`).
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from evaluation.door import method_mission
from evaluation.folder import check_folder, reuse_finished
from evaluation.methods import Method
from evaluation.pool import Job, run_jobs
from evaluation.ports import DEFAULT_AGENT_PORTS, worker_port_ranges
from evaluation.reach_episodes import (
    DEFAULT_REACH_TIMEOUT_S,
    ReachRecord,
    reach_record_path,
    read_reach_record,
    run_reach_episode,
    write_reach_record,
)
from mission_skills.schema import MISSIONS_DIR

MISSION_PREFIX = "reach_"


def shipped_tasks(missions_dir: Path = MISSIONS_DIR) -> list[str]:
    """The reach tasks with a shipped mission (``reach_<task>.yaml``), by name."""
    return sorted(
        p.stem[len(MISSION_PREFIX) :] for p in missions_dir.glob(f"{MISSION_PREFIX}*.yaml")
    )


def parse_tasks(text: str, missions_dir: Path = MISSIONS_DIR) -> list[str]:
    """``"all"`` or ``"red_cube,window"`` -> tasks, in order; unknown names list the known."""
    known = shipped_tasks(missions_dir)
    if text.strip() == "all":
        return known
    tasks: list[str] = []
    for t in (x.strip() for x in text.split(",")):
        if t not in known:
            raise ValueError(f"--tasks: unknown task {t!r}; known: all, {', '.join(known)}")
        if t in tasks:
            raise ValueError(f"--tasks: {t!r} given twice")
        tasks.append(t)
    return tasks


@dataclass
class ReachEvalConfig:
    seeds: list[int]
    methods: list[Method]
    tasks: list[str]
    out: Path
    size: int | None = None  # wrist camera width = height override (the shipped: 96)
    jobs: int = 1
    episode_timeout_s: float = DEFAULT_REACH_TIMEOUT_S
    agent_ports: str = DEFAULT_AGENT_PORTS  # split between the workers
    missions_dir: Path = MISSIONS_DIR
    reuse: list[Path] = field(default_factory=list)

    def mission_file(self, task: str) -> Path:
        return self.missions_dir / f"{MISSION_PREFIX}{task}.yaml"

    def identity(self) -> dict[str, Any]:
        """What must match for a rerun to resume this folder (seeds, methods, tasks may grow)."""
        return {
            "task": "reach",
            "missions": {t: self.mission_file(t).read_text(encoding="utf-8") for t in self.tasks},
            "size": self.size,
            "methods": {m.key: m.spec for m in self.methods},
        }


def _aux_views(model_dir: str) -> int | None:
    """How many auxiliary views an ip2p model takes; None if its folder cannot say (the
    episode then fails with the backend's own error)."""
    from i2s_flight.foresight.models import read_manifest

    try:
        return int(read_manifest(Path(model_dir)).n_aux_views)
    except Exception:  # a broken folder: recorded per episode, not a refused eval
        return None


STEP_OPTIONS = ("step_m", "step_rad")


def reach_method_mission(base: dict[str, Any], m: Method, size: int | None) -> dict[str, Any]:
    """The reach mission ``base`` flown with ``m``: its oracle keeps the mission's step
    sizes; a multi-view ip2p model (wrist + overhead) gets the overhead camera."""
    from mission_skills.schema_arm import ARM_SKILLS

    if m.skill is not None and m.skill not in ARM_SKILLS:
        raise ValueError(
            f"--methods: {m.spec!r} runs the {m.skill!r} skill, which arm missions do not "
            f"have (their skills: {', '.join(ARM_SKILLS)}); use a foresight method "
            "(oracle, rtvs-final, cam-axis, ip2p:DIR)"
        )
    data = method_mission(base, m, size, keep_base_options=True)
    old = base.get("foresight") or {}
    if m.foresight == "oracle" and old.get("backend") != "oracle":
        # The mission's step along the straight way (the learned editor's step_m and
        # step_rad) is the oracle's waypoint spacing too: both walk the same path.
        steps = {k: v for k, v in (old.get("options") or {}).items() if k in STEP_OPTIONS}
        data["foresight"]["options"] = {**steps, **data["foresight"]["options"]}
    model_dir = m.foresight_options.get("model_dir")
    if m.foresight == "ip2p" and isinstance(model_dir, str):
        n_aux = _aux_views(model_dir)
        if n_aux is not None and n_aux > 1:
            raise ValueError(
                f"--methods: {m.spec!r}: the model takes {n_aux} auxiliary views; the arm "
                "has one (the overhead camera)"
            )
        if n_aux == 1:
            data.setdefault("camera", {})["overhead"] = True
    if m.foresight == "reach_warp" and isinstance(model_dir, str):
        views = _warp_views(model_dir)
        if views is not None:
            data.setdefault("camera", {})["overhead"] = views > 1
    return data


def _warp_views(model_dir: str) -> int | None:
    """How many views a reach_warp model reads (None: unreadable; the mission says why)."""
    try:
        config = json.loads((Path(model_dir) / "config.json").read_text(encoding="utf-8"))
        return int(config.get("views", 1))
    except (OSError, ValueError, TypeError):
        return None


def build_missions(cfg: ReachEvalConfig) -> dict[tuple[str, str], dict[str, Any]]:
    """(task, method key) -> the mission it flies (as plain data); refuses what the reach
    missions cannot fly, before anything is written."""
    built = {}
    for task in cfg.tasks:
        base = yaml.safe_load(cfg.mission_file(task).read_text(encoding="utf-8"))
        if not isinstance(base, dict):
            raise ValueError(f"{cfg.mission_file(task)}: not a mission (expected a mapping)")
        for m in cfg.methods:
            built[task, m.key] = reach_method_mission(base, m, cfg.size)
    return built


def write_missions(
    out: Path, built: dict[tuple[str, str], dict[str, Any]]
) -> dict[tuple[str, str], Path]:
    """(task, method key) -> ``OUT/missions/<task>/<method>.yaml``."""
    paths = {}
    for (task, key), data in built.items():
        p = out / "missions" / task / f"{key}.yaml"
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
        paths[task, key] = p
    return paths


def _reuse(cfg: ReachEvalConfig) -> int:
    mine = cfg.identity()

    def pairs(folder: Path, theirs: dict[str, Any]) -> Iterator[tuple[Path, Path]]:
        for m in cfg.methods:
            if theirs.get("methods", {}).get(m.key) != m.spec:
                continue
            for t in cfg.tasks:
                if theirs.get("missions", {}).get(t) != mine["missions"][t]:
                    continue
                for s in cfg.seeds:
                    yield (
                        reach_record_path(folder, m.key, t, s),
                        reach_record_path(cfg.out, m.key, t, s),
                    )

    return reuse_finished(
        cfg.reuse, mine, ("task", "size"), pairs, lambda p: read_reach_record(p) is not None
    )


def _cells(cfg: ReachEvalConfig) -> list[tuple[Method, str, int]]:
    """Seed by seed, so an evaluation cut short has every task and method on its first seeds."""
    return [(m, t, s) for s in cfg.seeds for t in cfg.tasks for m in cfg.methods]


def run_reach_eval(
    cfg: ReachEvalConfig, progress: Callable[[str], None] = print
) -> list[ReachRecord]:
    """Run what is missing and return every record of (seeds x tasks x methods), in order."""
    if not cfg.tasks:
        raise ValueError("--tasks: no task to evaluate")
    ports = worker_port_ranges(cfg.agent_ports, cfg.jobs)
    built = build_missions(cfg)
    check_folder(cfg.out, cfg.identity())
    missions = write_missions(cfg.out, built)
    reused = _reuse(cfg)
    todo = [
        c
        for c in _cells(cfg)
        if read_reach_record(reach_record_path(cfg.out, c[0].key, *c[1:])) is None
    ]
    if reused:
        progress(f"reused {reused} finished episode(s) from {', '.join(map(str, cfg.reuse))}")
    total = len(_cells(cfg))
    progress(
        f"eval reach: {len(cfg.methods)} methods x {len(cfg.tasks)} tasks x {len(cfg.seeds)} "
        f"seeds = {total} episodes, {total - len(todo)} already done, {len(todo)} to run "
        f"with {cfg.jobs} job(s) (agent ports {', '.join(ports)}) -> {cfg.out}"
    )

    def job(m: Method, t: str, s: int) -> Job[ReachRecord]:
        return Job(
            label=f"{m.key} {t} seed {s}",
            run=lambda slot: run_reach_episode(
                missions[t, m.key], m.key, t, s, cfg.out, ports[slot], cfg.episode_timeout_s
            ),
            failed=lambda err: ReachRecord(m.key, t, s, False, "crashed", None, error=err),
        )

    run_jobs([job(*c) for c in todo], cfg.jobs, lambda r: write_reach_record(cfg.out, r), progress)
    records = []
    for m, t, s in _cells(cfg):
        found = read_reach_record(reach_record_path(cfg.out, m.key, t, s))
        assert found is not None, (m.key, t, s)
        records.append(found)
    return records
