"""One reach episode: ``i2s-flight mission reach_<task>.yaml`` in its own process (which
starts its own simulated arm agent), and its record.

The record (``OUT/episodes/<method>/<task>/<seed>.json``, written atomically once the
episode is over) holds the simulator judge's verdict right after ``imagine_servo``: the
paper's success test (3 cm, 0.03 quaternion-difference norm, no collision) and the
errors it measured. A crash, a timeout or a bad exit is a failure with its error.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from evaluation.episodes import MissionRun, run_mission_process, write_json_atomic
from evaluation.stats import quat_chord_to_deg
from i2s_flight.app.embedded_agent import PORTS_ENV as AGENT_PORTS_ENV

#: Reach episodes take seconds of wall time each; one that hangs is cut short here.
DEFAULT_REACH_TIMEOUT_S = 300.0
SERVO_SKILL = "imagine_servo"


@dataclass
class ReachRecord:
    method: str  # Method.key
    task: str
    seed: int
    success: bool
    outcome: str  # reached, collision, missed, failed, timeout, crashed
    exit_code: int | None
    lin_err_m: float | None = None  # judge: camera position error after imagine_servo
    rot_err: float | None = None  # judge: min(|q - q*|, |q + q*|)
    rot_err_deg: float | None = None  # the same rotation error as an angle
    servo_time_s: float | None = None  # sim time the imagine_servo step took
    subgoals: int | None = None
    contacts: list[str] = field(default_factory=list)
    error: str = ""
    wall_s: float = 0.0
    run_dir: str = ""
    agent_ports: str = ""  # the $I2S_AGENT_PORTS range the episode's agent was given

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> ReachRecord:
        return cls(**{k: data[k] for k in cls.__dataclass_fields__ if k in data})


def reach_record_path(out: Path, method_key: str, task: str, seed: int) -> Path:
    return out / "episodes" / method_key / task / f"{seed}.json"


def write_reach_record(out: Path, rec: ReachRecord) -> Path:
    return write_json_atomic(reach_record_path(out, rec.method, rec.task, rec.seed), rec.to_json())


def read_reach_record(path: Path) -> ReachRecord | None:
    """A finished episode's record; None if it is missing or unreadable (redo it)."""
    try:
        return ReachRecord.from_json(json.loads(path.read_text(encoding="utf-8")))
    except (OSError, ValueError, TypeError, KeyError):
        return None


def _number(x: Any) -> float | None:
    return float(x) if isinstance(x, (int, float)) and x == x else None


def reach_record(
    method_key: str, task: str, seed: int, run: MissionRun, agent_ports: str = ""
) -> ReachRecord:
    """The record of a finished child (its summary.json, exit code and error)."""
    summary = run.summary()
    judge = summary.get("judge") or {}
    outcome = str(summary.get("outcome") or "crashed")
    if run.error.startswith("timeout"):
        outcome = "timeout"
    success = run.exit_code == 0 and outcome == "reached" and not run.error
    if not success:
        if outcome == "running":
            outcome = "missed"  # judged, but outside the tolerance
        elif outcome in ("unknown", "reached"):
            outcome = "failed"  # no verdict, or a later step (grasp) failed
    error = run.error
    report = summary.get("report") or {}
    if not error and not success:
        error = str(summary.get("failure") or report.get("failure") or "")
    servo_time_s = subgoals = None
    for step in report.get("steps", []):
        if step.get("skill") == SERVO_SKILL:
            t0, t1 = _number(step.get("t_start_s")), _number(step.get("t_end_s"))
            servo_time_s = t1 - t0 if t0 is not None and t1 is not None else None
            n = (step.get("data") or {}).get("subgoals")
            subgoals = int(n) if isinstance(n, (int, float)) else None
    rot = _number(judge.get("rot_err"))
    return ReachRecord(
        method=method_key,
        task=task,
        seed=seed,
        success=success,
        outcome=outcome,
        exit_code=run.exit_code,
        lin_err_m=_number(judge.get("lin_err_m")),
        rot_err=rot,
        rot_err_deg=quat_chord_to_deg(rot) if rot is not None else None,
        servo_time_s=servo_time_s,
        subgoals=subgoals,
        contacts=[str(c) for c in judge.get("contacts") or []],
        error=error,
        wall_s=round(run.wall_s, 1),
        run_dir=str(run.run_dir or ""),
        agent_ports=agent_ports,
    )


def run_reach_episode(
    mission_path: Path,
    method_key: str,
    task: str,
    seed: int,
    out: Path,
    agent_ports: str,
    timeout_s: float = DEFAULT_REACH_TIMEOUT_S,
) -> ReachRecord:
    """Fly ``mission_path`` on ``seed``; its agent binds a port in ``agent_ports``."""
    run = run_mission_process(
        mission_path,
        seed,
        out / "runs" / method_key / task / str(seed),
        timeout_s,
        env_extra={AGENT_PORTS_ENV: agent_ports},
    )
    return reach_record(method_key, task, seed, run, agent_ports)
