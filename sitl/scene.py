"""What a built scene is: the :class:`World` (its bodies, spawn, bounds, door, light)
and the vehicle's size for collision checks; NED in, PyBullet's ENU inside. The scenes
themselves are built by :mod:`sitl.world` (by name)."""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pybullet as pb

from i2s_flight.frames import R_ENU_NED, matrix_to_quat, quat_multiply

VEHICLE_RADIUS_M = 0.15
VEHICLE_HEIGHT_M = 0.12
# Sphere around the vehicle cylinder, for the broad-phase query.
_VEHICLE_BOUND_M = math.hypot(VEHICLE_RADIUS_M, VEHICLE_HEIGHT_M / 2.0) + 0.02
# Where the collision probe waits between queries (ENU), far below everything.
_PROBE_PARK_ENU = (0.0, 0.0, -1000.0)
_Q_ENU_NED = matrix_to_quat(R_ENU_NED)
_IDENTITY_XYZW = (0.0, 0.0, 0.0, 1.0)


def ned_to_enu(p_ned: np.ndarray) -> np.ndarray:
    return R_ENU_NED @ np.asarray(p_ned, dtype=np.float64).reshape(3)


def _xyzw(q_wxyz: np.ndarray) -> tuple[float, float, float, float]:
    return (float(q_wxyz[1]), float(q_wxyz[2]), float(q_wxyz[3]), float(q_wxyz[0]))


@dataclass(frozen=True)
class Door:
    """A door opening in a wall. ``center_ned_m``: centre of the clear opening (x is the
    wall's mid-plane, y the lateral centre, z = -height/2). The vehicle crosses it going
    along ``normal_ned``."""

    center_ned_m: np.ndarray
    width_m: float
    height_m: float
    wall_thickness_m: float
    normal_ned: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))

    def __post_init__(self) -> None:
        object.__setattr__(
            self, "center_ned_m", np.asarray(self.center_ned_m, dtype=np.float64).reshape(3)
        )
        n = np.asarray(self.normal_ned, dtype=np.float64).reshape(3)
        object.__setattr__(self, "normal_ned", n / np.linalg.norm(n))

    @property
    def lateral_ned(self) -> np.ndarray:
        """Unit vector along the opening's width (right of the crossing direction)."""
        lat = np.cross(np.array([0.0, 0.0, 1.0]), self.normal_ned)
        return lat / np.linalg.norm(lat)

    def to_json(self) -> dict[str, Any]:
        return {
            "center_ned_m": [float(v) for v in self.center_ned_m],
            "width_m": self.width_m,
            "height_m": self.height_m,
            "wall_thickness_m": self.wall_thickness_m,
            "normal_ned": [float(v) for v in self.normal_ned],
        }


@dataclass(frozen=True)
class Lighting:
    """The scene light for TinyRenderer. ``direction_ned`` points from the scene towards
    the light (so light from above has a negative z); coefficients weight the ambient,
    diffuse and specular terms."""

    direction_ned: np.ndarray
    color_rgb: tuple[float, float, float] = (1.0, 1.0, 1.0)
    ambient: float = 0.6
    diffuse: float = 0.35
    specular: float = 0.05
    distance_m: float = 10.0

    @property
    def direction_enu(self) -> np.ndarray:
        return R_ENU_NED @ np.asarray(self.direction_ned, dtype=np.float64)

    def to_json(self) -> dict[str, Any]:
        return {
            "direction_ned": [float(v) for v in self.direction_ned],
            "color_rgb": list(self.color_rgb),
            "ambient": self.ambient,
            "diffuse": self.diffuse,
            "specular": self.specular,
        }


def _default_light() -> Lighting:
    d = np.array([0.3, 0.2, -1.0])
    return Lighting(direction_ned=d / np.linalg.norm(d))


@dataclass
class World:
    """A built scene on one PyBullet client. Public geometry is NED (home = spawn)."""

    name: str
    seed: int
    client_id: int
    door: Door | None
    spawn_p_ned_m: np.ndarray
    spawn_yaw_rad: float
    bounds_min_ned_m: np.ndarray
    bounds_max_ned_m: np.ndarray
    body_names: dict[int, str]
    light: Lighting = field(default_factory=_default_light)
    probe_body_id: int = -1
    floor_body_ids: frozenset[int] = frozenset()
    meta: dict[str, Any] = field(default_factory=dict)
    # Held around every PyBullet call on this client (renders come from other threads).
    lock: threading.RLock = field(default_factory=threading.RLock, repr=False, compare=False)

    def __post_init__(self) -> None:
        self._obstacles = frozenset(b for b in self.body_names if b not in self.floor_body_ids)

    def vehicle_collision(self, p_ned_m: np.ndarray, q_ned_frd: np.ndarray) -> str | None:
        """Name of what the vehicle's collision cylinder touches at this pose, else None.

        The cylinder (radius 0.15 m, height 0.12 m, axis along body z, centred on
        ``p_ned_m``) is moved there and tested with ``getClosestPoints`` (distance <= 0)
        against the scene's bodies found by a broad-phase box query; the floor is ignored.
        Touching several, it names the deepest contact.
        """
        p_enu = R_ENU_NED @ np.asarray(p_ned_m, dtype=np.float64).reshape(3)
        if not np.all(np.isfinite(p_enu)):
            raise ValueError(f"vehicle_collision: non-finite position p_ned_m={p_ned_m}")
        q = np.asarray(q_ned_frd, dtype=np.float64).reshape(4)
        q_enu = quat_multiply(_Q_ENU_NED, q / np.linalg.norm(q))
        lo = (p_enu - _VEHICLE_BOUND_M).tolist()
        hi = (p_enu + _VEHICLE_BOUND_M).tolist()
        cid = self.client_id
        with self.lock:
            pb.resetBasePositionAndOrientation(
                self.probe_body_id, p_enu.tolist(), _xyzw(q_enu), physicsClientId=cid
            )
            best: tuple[float, int] | None = None
            try:
                for body, _link in pb.getOverlappingObjects(lo, hi, physicsClientId=cid) or ():
                    if body not in self._obstacles:
                        continue
                    points = pb.getClosestPoints(self.probe_body_id, body, 0.0, physicsClientId=cid)
                    if points:
                        depth = min(pt[8] for pt in points)
                        if best is None or (depth, body) < best:
                            best = (depth, body)
            finally:
                pb.resetBasePositionAndOrientation(
                    self.probe_body_id, _PROBE_PARK_ENU, _IDENTITY_XYZW, physicsClientId=cid
                )
        return None if best is None else self.body_names[best[1]]

    def in_bounds(self, p_ned_m: np.ndarray) -> bool:
        p = np.asarray(p_ned_m, dtype=np.float64).reshape(3)
        return bool(
            np.all(np.isfinite(p))
            and np.all(p >= self.bounds_min_ned_m)
            and np.all(p <= self.bounds_max_ned_m)
        )

    def bodies_named(self, name: str) -> list[int]:
        """PyBullet ids of the bodies called exactly ``name`` (a wall has several)."""
        return sorted(b for b, n in self.body_names.items() if n == name)

    def remove(self) -> None:
        """Remove everything from this world's client (``resetSimulation``)."""
        with self.lock:
            pb.resetSimulation(physicsClientId=self.client_id)
            self.body_names = {}
            self._obstacles = frozenset()

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "seed": self.seed,
            "door": None if self.door is None else self.door.to_json(),
            "spawn_p_ned_m": [float(v) for v in self.spawn_p_ned_m],
            "spawn_yaw_rad": self.spawn_yaw_rad,
            "bounds_min_ned_m": [float(v) for v in self.bounds_min_ned_m],
            "bounds_max_ned_m": [float(v) for v in self.bounds_max_ned_m],
            "light": self.light.to_json(),
            "meta": self.meta,
        }
