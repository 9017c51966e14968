"""One evaluation episode: a mission flown in its own process, and its record.

The record (``OUT/episodes/<method>/<seed>.json``, written atomically once the episode
is over) is what the tables and plots are made from, so an interrupted evaluation
resumes by skipping the records that exist. A crash, a timeout or a bad exit is a
failure with its error, never a lost episode.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from i2s_flight.servo.metrics import SubgoalServo, from_servo_records

#: What an episode's wall time may reach before it is killed and recorded as a failure.
DEFAULT_EPISODE_TIMEOUT_S = 1200.0
_CLI = "from i2s_flight.app.cli import main; main()"


@dataclass
class EpisodeRecord:
    method: str  # Method.key
    seed: int
    success: bool
    outcome: str  # crossed, collision, out_of_bounds, timeout, crashed, failed, ...
    exit_code: int | None
    time_to_cross_s: float | None = None  # sim time from the start to the door plane
    subgoals: int | None = None
    error: str = ""
    wall_s: float = 0.0
    run_dir: str = ""
    pe_per_step: list[float] = field(default_factory=list)
    speed_m_s: list[float] = field(default_factory=list)
    rot_speed_rad_s: list[float] = field(default_factory=list)
    # per subgoal: i2s_flight.servo.metrics.SubgoalServo.to_json(); [] for records written
    # before it existed (the report then reads the run's flight log, if it is still there)
    servo: list[dict[str, Any]] = field(default_factory=list)
    eps_phi: float | None = None

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> EpisodeRecord:
        return cls(**{k: data[k] for k in cls.__dataclass_fields__ if k in data})


def record_path(out: Path, method_key: str, seed: int) -> Path:
    return out / "episodes" / method_key / f"{seed}.json"


def write_record(out: Path, rec: EpisodeRecord) -> Path:
    return write_json_atomic(record_path(out, rec.method, rec.seed), rec.to_json())


def write_json_atomic(path: Path, data: dict[str, Any]) -> Path:
    """Write ``path`` so that a reader sees the old file or the whole new one (resume)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=1) + "\n", encoding="utf-8")
    os.replace(tmp, path)
    return path


def read_record(path: Path) -> EpisodeRecord | None:
    """A finished episode's record; None if it is missing or unreadable (redo it)."""
    try:
        return EpisodeRecord.from_json(json.loads(path.read_text(encoding="utf-8")))
    except (OSError, ValueError, TypeError, KeyError):
        return None


def servo_log_records(flight_log: Path) -> list[dict[str, Any]]:
    """The ``servo`` records of a flight log ([] when it is gone; a torn last line of a
    killed flight is skipped)."""
    out = []
    try:
        with open(flight_log, encoding="utf-8") as f:
            for line in f:
                if '"servo"' not in line:  # cheap pre-filter; the kind is checked parsed
                    continue
                try:
                    rec = json.loads(line)
                except ValueError:
                    continue
                if isinstance(rec, dict) and rec.get("kind") == "servo":
                    out.append(rec)
    except OSError:
        pass
    return out


def _servo_series(records: list[dict[str, Any]]) -> tuple[list[float], list[float], list[float]]:
    nan = float("nan")
    pe = [float(d.get("photometric_error", nan)) for d in records]
    v = [float(d.get("speed_m_s", nan)) for d in records]
    w = [float(d.get("rot_speed_rad_s", nan)) for d in records]
    return pe, v, w


def servo_figures(records: list[dict[str, Any]], eps_phi: float) -> list[SubgoalServo]:
    """Per-subgoal convergence figures (:mod:`i2s_flight.servo.metrics`) of servo records."""
    usable = [r for r in records if {"subgoal", "photometric_error", "v_m_s", "t_s"} <= set(r)]
    return from_servo_records(usable, eps_phi)


def mission_eps_phi(mission_file: str | None, default: float = 650.0) -> float:
    """The imagine-servo step's ``eps_phi`` of a mission file (the schema's default when the
    file or the step is missing)."""
    import yaml

    try:
        data = yaml.safe_load(Path(str(mission_file)).read_text(encoding="utf-8"))
        for step in data.get("steps", []):
            if step.get("skill") == "imagine_servo":
                return float(step.get("eps_phi", default))
    except (OSError, ValueError, AttributeError, TypeError, yaml.YAMLError):
        pass
    return default


def _record_from_run(
    method_key: str, seed: int, run_dir: Path | None, code: int | None, error: str, wall_s: float
) -> EpisodeRecord:
    summary: dict[str, Any] = {}
    if run_dir is not None:
        try:
            summary = json.loads((run_dir / "summary.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            summary = {}
    sitl = summary.get("sitl") or {}
    outcome = str(summary.get("outcome") or "crashed")
    if error.startswith("timeout"):
        outcome = "timeout"
    success = code == 0 and outcome == "crossed"
    if not success and outcome in ("running", "unknown", "not_crossed"):
        outcome = "failed"  # the mission ended before the simulator judged the flight
    subgoals = None
    for step in (summary.get("report") or {}).get("steps", []):
        if step.get("skill") == "imagine_servo":
            subgoals = (step.get("data") or {}).get("subgoals")
    if not error and not success:
        error = str(summary.get("failure") or (summary.get("report") or {}).get("failure") or "")
    log = servo_log_records(run_dir / "flight.jsonl") if run_dir else []
    pe, v, w = _servo_series(log)
    eps_phi = mission_eps_phi(summary.get("file"))
    return EpisodeRecord(
        method=method_key,
        seed=seed,
        success=success,
        outcome=outcome,
        exit_code=code,
        time_to_cross_s=float(sitl["t_s"]) if success and "t_s" in sitl else None,
        subgoals=int(subgoals) if isinstance(subgoals, (int, float)) else None,
        error=error,
        wall_s=round(wall_s, 1),
        run_dir=str(run_dir or ""),
        pe_per_step=pe,
        speed_m_s=v,
        rot_speed_rad_s=w,
        servo=[f.to_json() for f in servo_figures(log, eps_phi)],
        eps_phi=eps_phi,
    )


@dataclass(frozen=True)
class MissionRun:
    """What one ``i2s-flight mission`` child left: its run folder, exit code, error."""

    run_dir: Path | None
    exit_code: int | None
    error: str  # "" when the child exited 0 or 1 and wrote its summary
    wall_s: float

    def summary(self) -> dict[str, Any]:
        """The run's summary.json, or {} when there is none (crashed, killed)."""
        if self.run_dir is None:
            return {}
        try:
            data = json.loads((self.run_dir / "summary.json").read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return {}
        return data if isinstance(data, dict) else {}


def run_mission_process(
    mission_path: Path,
    seed: int,
    runs: Path,
    timeout_s: float = DEFAULT_EPISODE_TIMEOUT_S,
    env_extra: dict[str, str] | None = None,
    extra_args: tuple[str, ...] = (),
) -> MissionRun:
    """``i2s-flight mission mission_path --seed seed`` in a child process, run folders
    under ``runs`` (its output in ``runs/mission.log``); killed after ``timeout_s``."""
    runs.mkdir(parents=True, exist_ok=True)
    log_path = runs / "mission.log"
    env = {**os.environ, **(env_extra or {})}
    env.setdefault("OMP_NUM_THREADS", "1")  # parallel episodes share the cores
    cmd = [sys.executable, "-c", _CLI, "mission", str(mission_path), "--seed", str(seed)]
    cmd += ["--out", str(runs), "--no-live", "--no-plots", *extra_args]
    t0 = time.monotonic()
    code: int | None = None
    error = ""
    with open(log_path, "w", encoding="utf-8") as log:
        proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=env)
        try:
            code = proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
            error = f"timeout: no result within {timeout_s:.0f} s (wall)"
        except BaseException:
            proc.kill()
            proc.wait()
            raise
    wall_s = time.monotonic() - t0
    run_dirs = sorted(p for p in runs.iterdir() if p.is_dir())
    run_dir = run_dirs[-1] if run_dirs else None
    if not error and code not in (0, 1):
        error = f"exit {code}: " + _tail(log_path)
    elif not error and (run_dir is None or not (run_dir / "summary.json").is_file()):
        error = f"no flight summary written (exit {code}): " + _tail(log_path)
    return MissionRun(run_dir, code, error, wall_s)


def run_episode(
    mission_path: Path,
    method_key: str,
    seed: int,
    out: Path,
    timeout_s: float = DEFAULT_EPISODE_TIMEOUT_S,
    deterministic: bool = False,
    world: str = "door",
    record: bool = True,
) -> EpisodeRecord:
    """Fly ``mission_path`` on ``seed`` in the embedded SITL's ``world`` with ``i2s-flight
    mission`` in a child process (``--deterministic``: on the simulator's frames,
    reproducible; ``record=False``: ``--no-record``, no flight.rrd)."""
    args = ("--world", world) + (("--deterministic",) if deterministic else ())
    args += () if record else ("--no-record",)
    run = run_mission_process(
        mission_path, seed, out / "runs" / method_key / str(seed), timeout_s, extra_args=args
    )
    return _record_from_run(method_key, seed, run.run_dir, run.exit_code, run.error, run.wall_s)


def _tail(path: Path, n_chars: int = 600) -> str:
    try:
        text = path.read_text(encoding="utf-8", errors="replace")
    except OSError:
        return ""
    return " ".join(text[-n_chars:].split())
