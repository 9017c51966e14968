"""The seeded start pose of a reach episode, drawn around the pre-grasp pose.

One draw (rng stream ``[seed, START_STREAM, crc32(task)]`` of :mod:`manipulation.xarm_sim`):

1. Position: ``distance_m`` (15-30 cm) from the pre-grasp camera position, backed off
   along its view (away from the target) and turned up to ``cone_deg`` off that line.
2. Orientation: the pre-grasp orientation turned toward the target (look-at) plus a
   random turn, the whole at most ``max_rot_deg`` (15 deg) from the pre-grasp one.
3. Checks: the target's view point inside the image (10 % margin), the camera in
   ``START_BOX_M`` and ``MIN_CAM_RADIUS_M`` from the base's axis, and the straight expert
   path from the pre-grasp pose back to the start followed by IK in small steps from
   the pre-grasp joints (so start and goal share one arm branch), with ``CLEARANCE_M``
   from everything and away from singularities at every step, no joint travelling
   more than ``MAX_JOINT_TRAVEL_RAD``. Drawn again otherwise, up to ``tries`` times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from i2s_flight.frames import invert_transform, make_transform
from manipulation.expert import ExpertPath
from manipulation.poses import look_at, matrix_to_rotvec, rotvec_to_matrix
from manipulation.sim_camera import CameraModel
from manipulation.tasks import TaskLayout
from manipulation.xarm_model import XArmModel

DISTANCE_M = (0.15, 0.30)
CONE_DEG = 50.0
MAX_ROT_DEG = 15.0
# Where the start camera may be (base frame, metres): inside the agent's default
# workspace box (docs/manipulation.md, 0.10..0.75, -0.5..0.5, 0.05..0.80) with margin.
START_BOX_M = ((0.12, -0.47, 0.08), (0.73, 0.47, 0.78))
PATH_CHECKS = 8
TRIES = 150
CLEARANCE_M = 0.018  # from the scene and between the arm's own links (PyBullet reports up to 0.02)
MIN_DEXTERITY = 0.02  # smallest singular value of the Jacobian: far from singularities
MAX_JOINT_STEP_RAD = 0.5  # between path checks: more means a branch flip
# Start to goal, per joint: a 15-30 cm reach that needs more is a contortion (the arm
# folding around its base), where small deviations from the path touch its own links.
MAX_JOINT_TRAVEL_RAD = 1.0
MIN_CAM_RADIUS_M = 0.25  # the camera's distance from the base's axis


@dataclass(frozen=True)
class StartPose:
    T_base_cam: np.ndarray
    q_rad: np.ndarray
    tries: int


def _unit_perpendicular(rng: np.random.Generator, b: np.ndarray) -> np.ndarray:
    while True:
        u = rng.standard_normal(3)
        u -= (u @ b) * b
        n = float(np.linalg.norm(u))
        if n > 1e-6:
            return u / n


def draw_start_pose(
    rng: np.random.Generator,
    T_base_cam_goal: np.ndarray,
    view_point_m: np.ndarray,
    *,
    distance_m: tuple[float, float] = DISTANCE_M,
    cone_deg: float = CONE_DEG,
    max_rot_deg: float = MAX_ROT_DEG,
) -> np.ndarray:
    """Steps 1-2 of the module docstring (no checks)."""
    G = np.asarray(T_base_cam_goal, dtype=np.float64)
    back = -G[:3, 2]  # from the target toward the camera
    d = float(rng.uniform(*distance_m))
    alpha = math.radians(float(rng.uniform(0.0, cone_deg)))
    direction = math.cos(alpha) * back + math.sin(alpha) * _unit_perpendicular(rng, back)
    p = G[:3, 3] + d * direction
    R_look = look_at(p, view_point_m, G[:3, 1])[:3, :3]
    w = matrix_to_rotvec(G[:3, :3].T @ R_look)
    w = w + math.radians(float(rng.uniform(0.0, 8.0))) * _unit_perpendicular(
        rng, np.array([0.0, 0.0, 1.0]) if abs(w[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    )
    w = w if np.linalg.norm(w) > 1e-12 else np.zeros(3)
    limit = math.radians(max_rot_deg)
    if float(np.linalg.norm(w)) > limit:
        w *= limit / float(np.linalg.norm(w))
    return make_transform(G[:3, :3] @ rotvec_to_matrix(w), p)


def sample_start(
    model: XArmModel,
    camera: CameraModel,
    T_tool_cam: np.ndarray,
    layout: TaskLayout,
    body_names: dict[int, str],
    rng: np.random.Generator,
    q_goal: np.ndarray,
    *,
    tries: int = TRIES,
) -> StartPose | None:
    """A checked start pose (module docstring), or None if none is found in ``tries``.
    ``q_goal``: the arm's joints at the pre-grasp pose, where IK starts (so the start is
    on the same arm branch as the goal)."""
    T_cam_tool = invert_transform(T_tool_cam)
    for k in range(1, tries + 1):
        T = draw_start_pose(rng, layout.T_base_cam_goal, layout.view_point_m)
        p = T[:3, 3]
        if np.any(p < START_BOX_M[0]) or np.any(p > START_BOX_M[1]):
            continue
        if float(np.hypot(p[0], p[1])) < MIN_CAM_RADIUS_M:
            continue
        if not camera.sees(T, layout.view_point_m, 0.1):
            continue
        q = _walk_back(model, ExpertPath(T, layout.T_base_cam_goal), T_cam_tool, q_goal, body_names)
        if q is not None:
            return StartPose(T_base_cam=T, q_rad=q, tries=k)
    return None


def _touches(model: XArmModel, q: np.ndarray, body_names: dict[int, str]) -> bool:
    """Closer than CLEARANCE_M to anything, or near a singularity."""
    model.set_q(q)
    return bool(model.contacts(body_names, CLEARANCE_M)) or model.dexterity() < MIN_DEXTERITY


def _walk_back(
    model: XArmModel,
    path: ExpertPath,
    T_cam_tool: np.ndarray,
    q_goal: np.ndarray,
    body_names: dict[int, str],
) -> np.ndarray | None:
    """IK followed along the path from the pre-grasp pose back to the start, in small
    steps from ``q_goal`` (so the whole path stays on the goal's arm branch); the start's
    joints, or None if a step fails, jumps or comes too close to something."""
    q = np.asarray(q_goal, dtype=np.float64)
    travel = np.zeros_like(q)
    for f in np.linspace(1.0, 0.0, PATH_CHECKS + 1)[1:]:
        q_next = model.solve_ik(path.pose_at(float(f)) @ T_cam_tool, q)
        if q_next is None or float(np.abs(q_next - q).max()) > MAX_JOINT_STEP_RAD:
            return None
        travel += np.abs(q_next - q)
        if float(travel.max()) > MAX_JOINT_TRAVEL_RAD or _touches(model, q_next, body_names):
            return None
        q = q_next
    return q
