"""``oracle`` for reach missions: PRIVILEGED simulator foresight for an arm. Sim only.

Like the door oracle (:mod:`i2s_flight.foresight.oracle`), it needs no model: it reads
what only a simulator knows and asks the simulator for views.

1. The goal: the expert pre-grasp camera pose ``T_base_cam_goal``, from the arm agent's
   ``world`` queryable (``keys.world_info(robot)``, JSON: 16 floats, row-major), read
   at the first ``imagine()`` after :meth:`ReachOracle.reset` (or handed in).
2. The path (:func:`reach_path`), planned at that first ``imagine()`` from the current
   wrist pose (``frame.pose_true``, base -> cam_wrist): the position moves on the straight
   line and the orientation turns by slerp, both evenly, in ``count`` steps of at most
   ``step_m`` of translation and ``step_rad`` of rotation; the last waypoint is the
   pre-grasp pose itself. (The simulator's expert, ``manipulation.expert``, moves the
   same way; its start pose is drawn so that this straight path is clear of the scene.)
3. Each ``imagine()`` renders (through the agent's ``render/wrist`` queryable) the view at
   the waypoint ``lead`` steps ahead of the camera's progress along the path, never one
   before the last it returned. At the last waypoint it keeps returning that same view
   (the same array), so successive subgoals stop changing on arrival and Algorithm 1's
   ``eps_p`` test ends the loop at the pre-grasp pose.

:class:`ReachFinalImage` is the paper's RTVS baseline on the same machinery: one subgoal,
the view at the pre-grasp pose (the true final image), for every ``imagine()``.
"""

from __future__ import annotations

import asyncio
import json
import math
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from i2s_flight.foresight.base import (
    ForesightError,
    ForesightTimeout,
    Observation,
    Subgoal,
    check_subgoal,
)
from i2s_flight.frames import make_transform, matrix_to_quat, quat_to_matrix
from i2s_flight.link import keys
from i2s_flight.link.codec import PayloadError, decode_frame, encode_pose
from i2s_flight.types import Frame, Pose

BASE, CAM_WRIST = "base", "cam_wrist"
#: Rotation counts as this many metres per radian when a pose is matched to the path.
LEVER_M_PER_RAD = 0.1


def transform_from(values: Any, name: str) -> np.ndarray:
    """A 4x4 rigid transform from 16 row-major floats (or a 4x4 nesting); ValueError naming
    ``name`` otherwise."""
    try:
        T = np.asarray(values, dtype=np.float64).reshape(4, 4)
    except (TypeError, ValueError, OverflowError):  # OverflowError: an int beyond a float
        raise ValueError(f"{name}: expected 16 numbers (row-major 4x4), got {values!r}") from None
    R = T[:3, :3]
    if (
        not np.all(np.isfinite(T))
        or not np.allclose(R.T @ R, np.eye(3), atol=1e-6)
        or np.linalg.det(R) < 0
        or not np.allclose(T[3], [0.0, 0.0, 0.0, 1.0])
    ):
        raise ValueError(f"{name}: not a finite rigid transform: {T.tolist()}")
    return T


def _slerp(q0: np.ndarray, q1: np.ndarray, u: float) -> np.ndarray:
    q1 = -q1 if float(q0 @ q1) < 0.0 else q1
    dot = min(1.0, float(q0 @ q1))
    if dot > 0.9995:
        q = q0 + u * (q1 - q0)
        return q / np.linalg.norm(q)
    th = math.acos(dot)
    return (math.sin((1.0 - u) * th) * q0 + math.sin(u * th) * q1) / math.sin(th)


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> float:
    """The angle (rad) of the rotation between two orientations."""
    c = (float(np.trace(np.asarray(R_a).T @ np.asarray(R_b))) - 1.0) / 2.0
    return math.acos(max(-1.0, min(1.0, c)))


@dataclass(frozen=True)
class ReachPath:
    """Waypoints ``T_base_cam`` at path fractions ``u`` (0: the start, 1: the goal)."""

    waypoints: tuple[np.ndarray, ...]
    u: np.ndarray
    T_start: np.ndarray
    T_goal: np.ndarray

    def __len__(self) -> int:
        return len(self.waypoints)

    def pose_at(self, u: float) -> np.ndarray:
        u = min(max(float(u), 0.0), 1.0)
        p = (1.0 - u) * self.T_start[:3, 3] + u * self.T_goal[:3, 3]
        q0, q1 = matrix_to_quat(self.T_start[:3, :3]), matrix_to_quat(self.T_goal[:3, :3])
        return make_transform(quat_to_matrix(_slerp(q0, q1, u)), p)

    def progress(self, T_base_cam: np.ndarray, samples: int = 201) -> float:
        """The path fraction nearest to a pose (rotation weighted by ``LEVER_M_PER_RAD``)."""
        T = np.asarray(T_base_cam, dtype=np.float64)
        best_u, best_d = 0.0, math.inf
        for u in np.linspace(0.0, 1.0, samples):
            P = self.pose_at(float(u))
            d = (
                float(np.linalg.norm(P[:3, 3] - T[:3, 3])) ** 2
                + (LEVER_M_PER_RAD * rotation_angle(P[:3, :3], T[:3, :3])) ** 2
            )
            if d < best_d:
                best_u, best_d = float(u), d
        return best_u


def reach_path(
    T_start: np.ndarray, T_goal: np.ndarray, *, step_m: float = 0.06, step_rad: float = 0.15
) -> ReachPath:
    """The straight, evenly turning path of the module docstring (step 2)."""
    if not (math.isfinite(step_m) and step_m > 0 and math.isfinite(step_rad) and step_rad > 0):
        raise ValueError(f"reach_path: step_m and step_rad must be > 0, got {step_m}, {step_rad}")
    T0 = transform_from(T_start, "reach_path: T_start")
    T1 = transform_from(T_goal, "reach_path: T_goal")
    dist = float(np.linalg.norm(T1[:3, 3] - T0[:3, 3]))
    angle = rotation_angle(T0[:3, :3], T1[:3, :3])
    count = max(1, math.ceil(max(dist / step_m, angle / step_rad) - 1e-9))
    u = np.arange(1, count + 1) / count
    path = ReachPath((), u, T0, T1)
    waypoints = tuple(path.pose_at(float(x)) for x in u[:-1]) + (T1.copy(),)
    return ReachPath(waypoints, u, T0, T1)


class _AgentQueries:
    """The agent's privileged queryables (world, render) over a shared Zenoh session."""

    def __init__(self, session: Any, robot: str, timeout_s: float) -> None:
        if session is None:
            raise ValueError("the reach oracle needs the mission's Zenoh session")
        if not timeout_s > 0:
            raise ValueError(f"timeout_s: must be > 0, got {timeout_s}")
        self.session = session
        self.world_key = keys.world_info(robot)
        self.render_key = keys.render(robot, "wrist")
        self.timeout_s = timeout_s
        self._lock = threading.Lock()  # one query at a time per oracle

    def _get(self, key: str, payload: bytes | None) -> bytes:
        deadline = time.monotonic() + self.timeout_s
        with self._lock:
            while True:
                left = max(deadline - time.monotonic(), 0.01)
                for reply in self.session.get(key, payload=payload, timeout=left):
                    if reply.ok is None:
                        reason = reply.err.payload.to_string()
                        raise ForesightError(f"oracle: {key} refused: {reason}")
                    return bytes(reply.ok.payload.to_bytes())
                # No reply: right after a session opens, Zenoh may answer "nobody" at once
                # while the routes are being learnt; ask again until the deadline.
                if time.monotonic() + 0.05 >= deadline:
                    raise ForesightTimeout(
                        f"oracle: no reply on {key} within {self.timeout_s} s (is the "
                        "simulated arm agent running?)"
                    )
                time.sleep(0.05)

    def goal(self) -> np.ndarray:
        world = json.loads(self._get(self.world_key, None))
        if "T_base_cam_goal" not in world:
            raise ForesightError(
                f"oracle: {self.world_key} has no T_base_cam_goal: {sorted(world)}"
            )
        try:
            return transform_from(world["T_base_cam_goal"], "world.T_base_cam_goal")
        except ValueError as e:
            raise ForesightError(f"oracle: {e}") from None

    def render(self, T_base_cam: np.ndarray) -> Frame:
        pose = Pose(T_base_cam[:3, 3], matrix_to_quat(T_base_cam[:3, :3]), BASE, CAM_WRIST)
        try:
            return decode_frame(self._get(self.render_key, encode_pose(pose)))
        except PayloadError as e:
            raise ForesightError(f"oracle: render reply on {self.render_key}: {e}") from e


def _pose_of(observation: Observation) -> np.ndarray:
    pose = observation.frame.pose_true
    if pose is None:
        raise ForesightError(
            "oracle: the observation has no pose_true; the oracle is privileged and works "
            "only on simulator frames"
        )
    if (pose.parent, pose.child) != (BASE, CAM_WRIST):
        raise ForesightError(
            f"oracle: pose_true must be {BASE} -> {CAM_WRIST}, got {pose.parent} -> {pose.child}"
        )
    return make_transform(quat_to_matrix(pose.q_wxyz), pose.p_m)


class ReachOracle:
    """PRIVILEGED reach foresight (module docstring). ``session``: the mission's Zenoh
    session (the agent's queryables); ``goal``: the pre-grasp pose, if known (else read
    from the agent's world at the first ``imagine()``); ``step_m``/``step_rad``: the
    waypoint spacing; ``lead``: how many waypoints ahead of the camera's progress."""

    name = "oracle"
    privileged = True

    def __init__(
        self,
        *,
        session: Any,
        robot: str = "xarm",
        goal: Sequence[float] | np.ndarray | None = None,
        step_m: float = 0.06,
        step_rad: float = 0.15,
        lead: int = 1,
        timeout_s: float = 5.0,
    ) -> None:
        if int(lead) != lead or lead < 1:
            raise ValueError(f"ReachOracle.lead: expected an integer >= 1, got {lead!r}")
        reach_path(np.eye(4), np.eye(4), step_m=step_m, step_rad=step_rad)  # checks the steps
        self._agent = _AgentQueries(session, robot, timeout_s)
        self._given_goal = None if goal is None else transform_from(goal, "ReachOracle.goal")
        self.step_m, self.step_rad, self.lead = float(step_m), float(step_rad), int(lead)
        self.goal: np.ndarray | None = self._given_goal
        self.path: ReachPath | None = None
        self._last_index = -1
        self._views: dict[int, Frame] = {}
        self.renders = 0

    def reset(self) -> None:
        """A new episode: forget the path, the views and (unless handed in) the goal."""
        self.goal = self._given_goal
        self.path = None
        self._last_index = -1
        self._views = {}

    def next_index(self, T_base_cam: np.ndarray) -> int:
        path = self.path
        if path is None:
            raise ForesightError("oracle: no path yet; imagine() plans it")
        u = path.progress(T_base_cam)
        reached = int(np.searchsorted(path.u, u + 1e-9))  # waypoints at or behind u
        k = min(reached - 1 + self.lead, len(path) - 1)
        return min(max(k, self._last_index + 1), len(path) - 1)

    async def _view(self, k: int) -> Frame:
        assert self.path is not None
        view = self._views.get(k)
        if view is None:
            view = await asyncio.to_thread(self._agent.render, self.path.waypoints[k])
            view.rgb.flags.writeable = False
            self._views[k] = view
            self.renders += 1
        return view

    async def imagine(self, observation: Observation, prompt: str) -> Subgoal:
        """The view ``lead`` waypoints ahead of ``observation.frame.pose_true``; ``prompt``
        is ignored (the world knows the task)."""
        t0 = time.perf_counter()
        T = _pose_of(observation)
        if self.goal is None:
            self.goal = await asyncio.to_thread(self._agent.goal)
        if self.path is None:
            self.path = reach_path(T, self.goal, step_m=self.step_m, step_rad=self.step_rad)
        path = self.path
        k = self.next_index(T)
        view = await self._view(k)
        self._last_index = k
        subgoal = Subgoal(
            rgb=view.rgb,
            stamp_s=observation.frame.stamp_s,
            source=self.name,
            info={
                "privileged": True,
                "waypoint": k,
                "waypoints": len(path),
                "final": k == len(path) - 1,
                "progress": path.progress(T),
                "latency_s": time.perf_counter() - t0,
            },
            pose_true=view.pose_true,
        )
        return check_subgoal(self.name, subgoal, observation)

    async def close(self) -> None:
        """Nothing to release: the session is the mission's."""


class ReachFinalImage:
    """``final-image`` for reach in the simulator: the view at the pre-grasp pose (the
    true final image, rendered once per episode), the paper's RTVS baseline."""

    name = "final-image"
    privileged = True

    def __init__(self, *, session: Any, robot: str = "xarm", timeout_s: float = 5.0) -> None:
        self._agent = _AgentQueries(session, robot, timeout_s)
        self._view: Frame | None = None

    def reset(self) -> None:
        self._view = None

    async def imagine(self, observation: Observation, prompt: str) -> Subgoal:
        if self._view is None:
            goal = await asyncio.to_thread(self._agent.goal)
            view = await asyncio.to_thread(self._agent.render, goal)
            view.rgb.flags.writeable = False
            self._view = view
        subgoal = Subgoal(
            self._view.rgb,
            observation.frame.stamp_s,
            self.name,
            {"privileged": True, "final": True},
            pose_true=self._view.pose_true,
        )
        return check_subgoal(self.name, subgoal, observation)

    async def close(self) -> None:
        """Nothing to release: the session is the mission's."""
