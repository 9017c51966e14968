"""Episode referee for the door task: crossed, collision, out of bounds or timeout.

The paper's success criterion: the camera, carried by a cylindrical drone of radius
15 cm, crosses the door without collision. Here:

- COLLISION: a step reports contact (``World.vehicle_collision``), or the path passes the
  door plane outside the opening (it went through the wall between two checks).
- CROSSED: the segment from the previous to the current position passes the door's
  mid-plane going along its normal, at a point inside the opening shrunk by the vehicle
  radius laterally and by half the cylinder height vertically, with no collision before.
- OUT_OF_BOUNDS: the position leaves the world's bounds (or is not finite).
- TIMEOUT: ``t_s - start_s`` reaches ``timeout_s``.

Checked in that order on each update. The first terminal result is latched.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Any

import numpy as np

from sitl.world import VEHICLE_HEIGHT_M, VEHICLE_RADIUS_M, World

TRAJECTORY_EVERY_S = 0.2
_TRAJECTORY_MAX = 20_000  # 4000 s at 5 Hz: a bound on the record, not a flight's length


class Outcome(str, Enum):
    RUNNING = "running"
    CROSSED = "crossed"
    COLLISION = "collision"
    OUT_OF_BOUNDS = "out_of_bounds"
    TIMEOUT = "timeout"


@dataclass
class EpisodeResult:
    """How an episode ended: ``t_s`` is the sim time of the deciding update, ``p_ned_m``
    where it happened (for a door-plane decision, the point where the path met the plane)."""

    outcome: Outcome
    t_s: float
    detail: str
    p_ned_m: list[float]

    @property
    def success(self) -> bool:
        return self.outcome is Outcome.CROSSED

    def to_json(self) -> dict[str, Any]:
        return {
            "outcome": self.outcome.value,
            "success": self.success,
            "t_s": self.t_s,
            "detail": self.detail,
            "p_ned_m": list(self.p_ned_m),
        }

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> EpisodeResult:
        return cls(
            Outcome(d["outcome"]),
            float(d["t_s"]),
            str(d["detail"]),
            [float(v) for v in d["p_ned_m"]],
        )


def _fmt(p: np.ndarray) -> str:
    return "(" + ", ".join(f"{v:.3f}" for v in p) + ")"


class Judge:
    """Feed it every step: ``update(t_s, p_prev_ned_m, p_ned_m, collision)``."""

    def __init__(self, world: World, timeout_s: float = 120.0, start_s: float = 0.0) -> None:
        if not timeout_s > 0:
            raise ValueError(f"Judge.timeout_s: must be > 0, got {timeout_s}")
        self.world = world
        self.timeout_s = float(timeout_s)
        self.start_s = float(start_s)
        self.result: EpisodeResult | None = None
        self.t_s = self.start_s
        self.p_ned_m: list[float] = [float(v) for v in world.spawn_p_ned_m]
        self.steps = 0
        # The true path, [t_s, n, e, d] every TRAJECTORY_EVERY_S of sim time, for the
        # flight's recording (i2s_flight/app/recording.py); kept after the verdict too.
        self.trajectory_true_ned: list[list[float]] = []

    def _finish(self, outcome: Outcome, t_s: float, p: np.ndarray, detail: str) -> EpisodeResult:
        self.result = EpisodeResult(outcome, float(t_s), detail, [float(v) for v in p])
        return self.result

    def _door_check(self, p0: np.ndarray, p1: np.ndarray) -> tuple[bool, np.ndarray, str] | None:
        """None if p0 -> p1 does not pass the door plane going +normal; else (inside, point, why)."""
        door = self.world.door
        if door is None:
            return None
        n, c = door.normal_ned, door.center_ned_m
        s0, s1 = float(n @ (p0 - c)), float(n @ (p1 - c))
        if not (s0 < 0.0 <= s1):
            return None
        x = p0 + (p1 - p0) * (-s0 / (s1 - s0))
        lateral = float(door.lateral_ned @ (x - c))
        vertical = float(x[2] - c[2])
        half_w = door.width_m / 2.0 - VEHICLE_RADIUS_M
        half_h = door.height_m / 2.0 - VEHICLE_HEIGHT_M / 2.0
        inside = abs(lateral) <= half_w and abs(vertical) <= half_h
        why = (
            f"door plane passed at {_fmt(x)}: lateral {lateral:+.3f} m (limit +-{half_w:.3f}), "
            f"vertical {vertical:+.3f} m from the centre (limit +-{half_h:.3f})"
        )
        return inside, x, why

    def update(
        self, t_s: float, p_prev_ned_m: np.ndarray, p_ned_m: np.ndarray, collision: str | None
    ) -> EpisodeResult | None:
        """The episode's terminal result, once there is one (then always that one)."""
        self._track(t_s, p_ned_m)
        if self.result is not None:
            return self.result
        p0 = np.asarray(p_prev_ned_m, dtype=np.float64).reshape(3)
        p1 = np.asarray(p_ned_m, dtype=np.float64).reshape(3)
        self.t_s, self.p_ned_m, self.steps = float(t_s), [float(v) for v in p1], self.steps + 1
        # 1. Contact reported by the caller.
        if collision is not None:
            return self._finish(Outcome.COLLISION, t_s, p1, f"touched {collision} at {_fmt(p1)}")
        # 2. Non-finite positions are out of any bounds.
        if not (np.all(np.isfinite(p0)) and np.all(np.isfinite(p1))):
            return self._finish(Outcome.OUT_OF_BOUNDS, t_s, p1, f"non-finite position {p0} -> {p1}")
        # 3. Through the door plane: inside the shrunk opening, or through the wall.
        door = self._door_check(p0, p1)
        if door is not None:
            inside, x, why = door
            if inside:
                return self._finish(Outcome.CROSSED, t_s, x, why)
            return self._finish(
                Outcome.COLLISION, t_s, x, "wall: " + why + " (outside the opening)"
            )
        # 4. Bounds, then 5. time.
        if not self.world.in_bounds(p1):
            return self._finish(
                Outcome.OUT_OF_BOUNDS,
                t_s,
                p1,
                f"{_fmt(p1)} left the bounds {_fmt(self.world.bounds_min_ned_m)}..{_fmt(self.world.bounds_max_ned_m)}",
            )
        if t_s - self.start_s >= self.timeout_s:
            return self._finish(
                Outcome.TIMEOUT, t_s, p1, f"no crossing within {self.timeout_s:g} s"
            )
        return None

    def where(self) -> str:
        """Where the vehicle is against the door, in words (for a record without a verdict:
        e.g. a mission that landed short of the door): "" without a door."""
        door = self.world.door
        if door is None:
            return ""
        p = np.asarray(self.p_ned_m, dtype=np.float64)
        d = p - door.center_ned_m
        ahead = -float(door.normal_ned @ d)
        side = float(door.lateral_ned @ d)
        up = -float(d[2])
        where = (
            f"{ahead:.2f} m short of the door plane"
            if ahead >= 0
            else (f"{-ahead:.2f} m past the door plane without passing the opening")
        )
        return (
            f"not crossed: {where}, {abs(side):.2f} m {'right' if side >= 0 else 'left'} of "
            f"and {abs(up):.2f} m {'above' if up >= 0 else 'below'} the door's centre at "
            f"{_fmt(p)}"
        )

    def _track(self, t_s: float, p_ned_m: np.ndarray) -> None:
        last = self.trajectory_true_ned[-1][0] if self.trajectory_true_ned else -math.inf
        if t_s - last >= TRAJECTORY_EVERY_S and len(self.trajectory_true_ned) < _TRAJECTORY_MAX:
            p = np.asarray(p_ned_m, dtype=np.float64).reshape(3)
            if np.all(np.isfinite(p)):
                self.trajectory_true_ned.append(
                    [round(float(t_s), 3), *(round(float(v), 4) for v in p)]
                )

    def to_json(self) -> dict[str, Any]:
        result = self.result or EpisodeResult(Outcome.RUNNING, self.t_s, self.where(), self.p_ned_m)
        return {
            **result.to_json(),
            "steps": self.steps,
            "timeout_s": self.timeout_s,
            "start_s": self.start_s,
            "world": self.world.to_json(),
            "trajectory_true_ned": self.trajectory_true_ned,
        }

    def write(self, path: str | os.PathLike[str]) -> None:
        """Write the JSON record (the result, or ``running`` if none yet) atomically."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.to_json(), indent=2, sort_keys=True))
        os.replace(tmp, path)
