"""``i2s-flight eval door``: every method on the same held-out door scenes.

1. Validate the methods, the seeds and the base mission; write one mission file per
   method (``OUT/missions/<method>.yaml``: the base mission with that method's
   foresight and controller) and ``OUT/eval.json`` (what this folder evaluates; a
   rerun with other settings is refused, naming what differs).
2. Fly every (method, seed) episode not yet recorded, ``--jobs`` at a time, each in
   its own ``i2s-flight mission`` process with its own embedded SITL in lockstep.
3. Write the table, the JSON of every episode and the plots (:mod:`.report`).
"""

from __future__ import annotations

import json
import logging
import shutil
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ThreadPoolExecutor, wait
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
from evaluation.methods import Method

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

    def identity(self) -> dict[str, Any]:
        """What must match for a rerun to resume this folder (seeds may grow)."""
        return {
            "task": "door",
            "mission": str(self.mission.resolve()),
            "mission_text": self.mission.read_text(encoding="utf-8"),
            "size": self.size,
            "methods": {m.key: m.spec for m in self.methods},
        }


def method_mission(base: dict[str, Any], m: Method, size: int | None) -> dict[str, Any]:
    """The base mission (as parsed YAML) flown with method ``m``."""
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
    else:
        data["foresight"] = {"backend": m.foresight, "options": dict(m.foresight_options)}
        for i in servo:
            if m.controller:
                steps[i]["controller"] = m.controller
    data["name"] = f"{data.get('name', 'mission')}_{m.key}".replace("-", "_").replace(".", "_")
    return data


def _check_folder(cfg: EvalConfig) -> None:
    path = cfg.out / "eval.json"
    mine = cfg.identity()
    if path.exists():
        try:
            theirs = json.loads(path.read_text(encoding="utf-8"))["identity"]
        except (OSError, ValueError, KeyError) as e:
            raise ValueError(f"{path}: unreadable ({e}); use a new --out folder") from e
        diffs = [k for k in mine if theirs.get(k) != mine[k]]
        diffs = [k for k in diffs if not (k == "methods" and _methods_subset(theirs, mine))]
        if diffs:
            raise ValueError(
                f"{cfg.out} holds an evaluation with other settings ({', '.join(diffs)} "
                "differ); use a new --out folder or the same arguments"
            )
        merged = {**theirs.get("methods", {}), **mine["methods"]}
        mine = {**mine, "methods": merged}
    cfg.out.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps({"identity": mine}, indent=1) + "\n", encoding="utf-8")


def _methods_subset(theirs: dict[str, Any], mine: dict[str, Any]) -> bool:
    """Methods may be added to a folder; a key must keep meaning the same method."""
    old = theirs.get("methods", {})
    return all(old.get(k, v) == v for k, v in mine["methods"].items())


def write_missions(cfg: EvalConfig) -> dict[str, Path]:
    base = yaml.safe_load(cfg.mission.read_text(encoding="utf-8"))
    if not isinstance(base, dict):
        raise ValueError(f"{cfg.mission}: not a mission (expected a mapping)")
    folder = cfg.out / "missions"
    folder.mkdir(parents=True, exist_ok=True)
    paths = {}
    for m in cfg.methods:
        p = folder / f"{m.key}.yaml"
        p.write_text(yaml.safe_dump(method_mission(base, m, cfg.size), sort_keys=False))
        paths[m.key] = p
    return paths


def _reuse(cfg: EvalConfig) -> int:
    """Copy finished episodes of the same mission, size and method spec from other folders."""
    mine = cfg.identity()
    copied = 0
    for folder in cfg.reuse:
        try:
            theirs = json.loads((folder / "eval.json").read_text(encoding="utf-8"))["identity"]
        except (OSError, ValueError, KeyError) as e:
            raise ValueError(f"--reuse {folder}: not a results folder ({e})") from e
        if any(theirs.get(k) != mine[k] for k in ("task", "mission_text", "size")):
            raise ValueError(
                f"--reuse {folder}: another mission or size; its episodes do not apply"
            )
        for m in cfg.methods:
            if theirs.get("methods", {}).get(m.key) != m.spec:
                continue
            for s in cfg.seeds:
                src, dst = record_path(folder, m.key, s), record_path(cfg.out, m.key, s)
                if read_record(dst) is None and read_record(src) is not None:
                    dst.parent.mkdir(parents=True, exist_ok=True)
                    shutil.copyfile(src, dst)
                    copied += 1
    return copied


def run_eval(cfg: EvalConfig, progress: Callable[[str], None] = print) -> list[EpisodeRecord]:
    """Fly what is missing and return every record of (methods x seeds), in order."""
    if cfg.jobs < 1:
        raise ValueError(f"--jobs must be >= 1, got {cfg.jobs}")
    _check_folder(cfg)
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
        f"eval door: {len(cfg.methods)} methods x {len(cfg.seeds)} seeds = {total} episodes, "
        f"{total - len(todo)} already done, {len(todo)} to fly with {cfg.jobs} job(s) -> {cfg.out}"
    )
    t0 = time.monotonic()
    done = 0
    with ThreadPoolExecutor(max_workers=cfg.jobs) as pool:
        pending: dict[Future[EpisodeRecord], tuple[Method, int]] = {}
        queue = list(todo)
        while queue or pending:
            while queue and len(pending) < cfg.jobs:
                m, s = queue.pop(0)
                f = pool.submit(
                    run_episode, missions[m.key], m.key, s, cfg.out, cfg.episode_timeout_s
                )
                pending[f] = (m, s)
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                m, s = pending.pop(f)
                try:
                    rec = f.result()
                except Exception as e:  # a bug in the runner itself: still a recorded failure
                    rec = EpisodeRecord(
                        m.key, s, False, "crashed", None, error=f"{type(e).__name__}: {e}"
                    )
                write_record(cfg.out, rec)
                done += 1
                elapsed = time.monotonic() - t0
                eta = elapsed / done * (len(todo) - done)
                detail = f" ({rec.error[:120]})" if rec.error and not rec.success else ""
                progress(
                    f"[{done}/{len(todo)}] {m.key} seed {s}: {rec.outcome}{detail}, "
                    f"{rec.wall_s:.0f} s wall; elapsed {elapsed / 60:.1f} min, eta {eta / 60:.1f} min"
                )
    records = []
    for s in cfg.seeds:
        for m in cfg.methods:
            found = read_record(record_path(cfg.out, m.key, s))
            assert found is not None, (m.key, s)
            records.append(found)
    return records
