"""``XArmSim``: the simulated xArm6 (an :class:`~manipulation.arm.Arm`) on its own
PyBullet DIRECT client, with a wrist camera, an overhead camera and the reach tasks.

- **Motion** (:meth:`XArmSim.apply_cam_twist`): the wrist-camera twist is taken to base
  axes and solved for joint velocities with damped least squares on the Jacobian of the
  camera's own point (PyBullet's ``calculateJacobian``; the same as the tool twist
  through the mount's adjoint), scaled down to ``max_joint_speed_rad_s`` (1 rad/s: the
  xArm allows 3.14) and clipped at the joint limits, integrated kinematically in
  ``substep_s`` steps. Each substep checks contacts between the arm and the scene and
  between its own non-adjacent links; the judge keeps them for the episode.
- **Cameras** (60 deg vertical field of view, square, TinyRenderer, no shadows): the
  wrist camera ``T_tool_cam`` (0.10 m ahead of the flange along the approach axis,
  0.07 m off it along tool x, axes as the tool's: it looks along the approach axis and
  the fingers stay out of its view) and the fixed overhead camera ``T_base_overhead``
  (0.8 m above the workspace looking down, image down toward the base). The arm is
  invisible to both (:mod:`manipulation.xarm_model`).
- **Episodes** (:meth:`XArmSim.reset`): the task's objects (:mod:`manipulation.tasks`)
  on a textured table with a back wall, a seeded light, and a seeded start pose 15-30 cm
  and at most 15 deg from the pre-grasp pose, reachable, with the target in view and
  the whole straight path to the pre-grasp pose clear (:mod:`manipulation.start_pose`).

Every PyBullet call holds one lock, so renders may come from another thread (a Zenoh
queryable) while the control loop moves the arm.
"""

from __future__ import annotations

import math
import threading
import zlib
from typing import Any

import numpy as np
import pybullet as pb

from i2s_flight.frames import invert_transform, make_transform
from i2s_flight.types import Frame
from manipulation.arm import CAMERA_NAMES, ArmError, ArmState
from manipulation.expert import ExpertPath
from manipulation.judge import EpisodeJudge
from manipulation.poses import T_to_list, check_transform, look_at
from manipulation.sim_camera import CameraModel, Light
from manipulation.start_pose import CLEARANCE_M, StartPose, sample_start
from manipulation.task_objects import SceneBuilder
from manipulation.tasks import ReachTask, TaskLayout, get_task
from manipulation.xarm_model import XArmModel, dls, ready_toward

T_TOOL_CAM = make_transform(np.eye(3), np.array([0.07, 0.0, 0.10]))
T_BASE_OVERHEAD = look_at(
    np.array([0.48, 0.0, 0.8]), np.array([0.48, 0.0, 0.0]), np.array([-1.0, 0.0, 0.0])
)
TASK_STREAM, LIGHT_STREAM, START_STREAM = 0x7A5C, 0x11E7, 0x57A7
_LAYOUT_TRIES = 10
_MOTION_DAMPING = 0.02
_MAX_DT_S = 1.0


def _check_twist(v_cam: np.ndarray) -> np.ndarray:
    v = np.asarray(v_cam, dtype=np.float64)
    if v.shape != (6,):
        raise ValueError(
            f"apply_cam_twist: v_cam must have shape (6,) [vx vy vz wx wy wz], got {v.shape}"
        )
    if not np.all(np.isfinite(v)):
        raise ValueError(f"apply_cam_twist: v_cam must be finite, got {v.tolist()}")
    return v


class XArmSim:
    """The simulated xArm6; :meth:`reset` starts an episode (the constructor does one)."""

    name = "xarm6-sim"
    n_joints = XArmModel.n_joints

    def __init__(
        self,
        task: str = "red_cube",
        seed: int = 0,
        *,
        image_size: int = 128,
        vfov_deg: float = 60.0,
        max_joint_speed_rad_s: float = 1.0,
        substep_s: float = 1.0 / 240.0,
    ) -> None:
        if not 0 < max_joint_speed_rad_s <= 3.14:
            raise ValueError(f"max_joint_speed_rad_s: need 0..3.14, got {max_joint_speed_rad_s}")
        if not 0 < substep_s <= 0.05:
            raise ValueError(f"substep_s: need 0 < substep_s <= 0.05, got {substep_s}")
        self.max_joint_speed_rad_s = float(max_joint_speed_rad_s)
        self.substep_s = float(substep_s)
        self.T_tool_cam = T_TOOL_CAM.copy()
        self.T_base_overhead = T_BASE_OVERHEAD.copy()
        self.cameras = {c: CameraModel(c, image_size, vfov_deg) for c in CAMERA_NAMES}
        self._lock = threading.RLock()
        self.cid = int(pb.connect(pb.DIRECT))
        self._closed = False
        self.model = XArmModel(self.cid)
        self._textures: dict[str, int] = {}
        self._scene = SceneBuilder(self.cid, 0, texture_ids=self._textures)
        self._light = Light()
        self._info: dict[str, Any] = {}
        self._judge = EpisodeJudge(np.eye(4))
        self.reset(task, seed)

    # ------------------------------------------------------------------ episodes

    def reset(self, task: str, seed: int) -> dict[str, Any]:
        """Build ``task`` with world ``seed`` and put the arm at its start pose; returns
        :meth:`world_info`. KeyError (listing the tasks) for an unknown task, ValueError
        for a bad seed (nothing changed then); ArmError if no layout and start pose is
        found (never seen in 250 episodes; the scene is then undefined until the next
        successful reset)."""
        reach = get_task(task)
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
            raise ValueError(f"reset: seed must be an integer >= 0, got {seed!r}")
        seed = int(seed)
        with self._lock:
            self._check_open()
            # 1.-2. The scene and the start pose.
            layout, start, tries = self._layout_and_start(reach, seed)
            tag = zlib.crc32(reach.name.encode())
            self._light = Light.random(np.random.default_rng([seed, LIGHT_STREAM, tag]))
            # 3. The episode's state.
            self.model.set_q(start.q_rad)
            self.model.set_gripper(False)
            self._t_s = 0.0
            self._dq = np.zeros(self.n_joints)
            self._limited: tuple[str, ...] = ()
            self._last_contacts: tuple[str, ...] = ()
            self._index = {c: 0 for c in CAMERA_NAMES}
            self._index_at = 0
            self._goal = layout.T_base_cam_goal.copy()
            self._start = start.T_base_cam.copy()
            self._judge.reset(self._goal)
            self._info = {
                "task": reach.name,
                "seed": seed,
                "prompt": reach.prompt,
                "target": layout.target,
                "view_point_m": [float(v) for v in layout.view_point_m],
                "T_base_cam_goal": T_to_list(self._goal),
                "T_base_cam_start": T_to_list(self._start),
                "T_tool_cam": T_to_list(self.T_tool_cam),
                "T_base_overhead": T_to_list(self.T_base_overhead),
                "objects": [o.to_json() for o in self._scene.objects],
                "light": self._light.to_json(),
                "layout_tries": tries,
                "start_tries": start.tries,
            }
            return self.world_info()

    def _layout_and_start(self, reach: ReachTask, seed: int) -> tuple[TaskLayout, StartPose, int]:
        """Steps 1-2 of :meth:`reset`: a layout whose pre-grasp pose the arm reaches with
        clearance (:meth:`_reachable_layout`), then a start pose for it
        (:func:`~manipulation.start_pose.sample_start`); the layout is redrawn when no
        start is found. Returns the number of layouts drawn too."""
        tag = zlib.crc32(reach.name.encode())  # two tasks of one seed start differently
        start_rng = np.random.default_rng([seed, START_STREAM, tag])
        layout_rng = np.random.default_rng([seed, TASK_STREAM])
        for tries in range(1, _LAYOUT_TRIES + 1):
            layout, q_goal = self._reachable_layout(reach, seed, layout_rng)
            start = sample_start(
                self.model,
                self.cameras["wrist"],
                self.T_tool_cam,
                layout,
                self._scene.body_names,
                start_rng,
                q_goal,
            )
            if start is not None:
                return layout, start, tries
        raise ArmError(
            f"xarm6-sim: task {reach.name!r} seed {seed}: no valid start pose in "
            f"{_LAYOUT_TRIES} layouts"
        )

    def _reachable_layout(
        self, reach: ReachTask, seed: int, rng: np.random.Generator
    ) -> tuple[TaskLayout, np.ndarray]:
        """Step 1 of :meth:`reset`: a layout and the arm's joints at its pre-grasp pose
        (IK from the ready pose turned toward it, with clearance)."""
        T_cam_tool = invert_transform(self.T_tool_cam)
        for _ in range(_LAYOUT_TRIES):
            layout = self._build_scene(reach, seed, rng)
            G = layout.T_base_cam_goal
            q_goal = self.model.solve_ik(G @ T_cam_tool, ready_toward(G[:3, 3]))
            if q_goal is not None and not self._contacts_at(q_goal, CLEARANCE_M):
                return layout, q_goal
        raise ArmError(f"xarm6-sim: task {reach.name!r} seed {seed}: no reachable layout")

    def _build_scene(self, reach: ReachTask, seed: int, rng: np.random.Generator) -> TaskLayout:
        s = self._scene
        s.remove_all()
        s.seed = seed
        table_style = str(rng.choice(["wood", "planks", "tiles", "fabric"]))
        s.box(
            "table",
            np.array([0.3, 0.0, -0.025]),  # the top at z = 0, where the base stands
            (1.4, 1.4, 0.05),
            tex=s.style_texture(table_style, 100),
            tile_m=float(rng.uniform(0.3, 0.5)),
        )
        wall_style = str(rng.choice(["plaster", "bricks", "wallpaper"]))
        s.box(
            "wall",
            np.array([1.25, 0.0, 0.2]),  # behind the workspace, for views that look ahead
            (0.1, 3.0, 2.0),
            tex=s.style_texture(wall_style, 101),
            tile_m=float(rng.uniform(0.8, 1.2)),
        )
        self.model.ignore_base_contacts(next(b for b, n in s.body_names.items() if n == "table"))
        layout: TaskLayout = reach.build(s, rng)
        return layout

    def _contacts_at(self, q_rad: np.ndarray, margin_m: float = 0.0) -> set[str]:
        keep = self.model.q.copy()
        self.model.set_q(q_rad)
        try:
            return self.model.contacts(self._scene.body_names, margin_m)
        finally:
            self.model.set_q(keep)

    def world_info(self) -> dict[str, Any]:
        """The episode: ``task``, ``seed``, ``prompt``, ``target``, ``T_base_cam_goal`` and
        ``T_base_cam_start`` (16 floats, row-major), ``T_tool_cam``, ``T_base_overhead``,
        ``objects`` ([{name, shape, p_m, q_wxyz, size_m, rgb}]), ``light``."""
        return dict(self._info)

    @property
    def T_base_cam_goal(self) -> np.ndarray:
        return self._goal.copy()

    @property
    def T_base_cam_start(self) -> np.ndarray:
        return self._start.copy()

    def expert_path(self) -> ExpertPath:
        """The expert's camera path of this episode, start to pre-grasp pose."""
        return ExpertPath(self._start, self._goal)

    @property
    def t_s(self) -> float:
        return self._t_s

    # ------------------------------------------------------------------ motion

    def apply_cam_twist(self, v_cam: np.ndarray, dt_s: float) -> None:
        """Move with the wrist-camera twist ``[vx vy vz wx wy wz]`` (cam_wrist axes, m/s,
        rad/s) for ``dt_s`` seconds of sim time (0 < dt_s <= 1)."""
        v = _check_twist(v_cam)
        dt = float(dt_s)
        if not (math.isfinite(dt) and 0.0 < dt <= _MAX_DT_S):
            raise ValueError(f"apply_cam_twist: dt_s must be in (0, {_MAX_DT_S}] s, got {dt_s}")
        with self._lock:
            self._check_open()
            m = self.model
            n = max(1, math.ceil(dt / self.substep_s - 1e-9))
            h = dt / n
            q0 = m.q.copy()
            limited: set[str] = set()
            touched: set[str] = set()
            for _ in range(n):
                T_cam, J = m.frame_and_jacobian(self.T_tool_cam)
                R = T_cam[:3, :3]
                dq = dls(J, np.concatenate([R @ v[:3], R @ v[3:]]), _MOTION_DAMPING)
                peak = float(np.abs(dq).max())
                if peak > self.max_joint_speed_rad_s:
                    dq *= self.max_joint_speed_rad_s / peak
                    limited.add("joint_speed")
                q = m.q + h * dq
                q_clipped = np.clip(q, m.q_lo, m.q_hi)
                if np.any(q_clipped != q):
                    limited.add("joint_limit")
                m.set_q(q_clipped)
                touched |= m.contacts(self._scene.body_names)
                self._t_s += h
            self._dq = (m.q - q0) / dt
            self._limited = tuple(sorted(limited))
            self._last_contacts = tuple(sorted(touched))
            self._judge.add_contacts(touched)

    def stop(self) -> None:
        """Zero velocity now (the sim moves only inside apply_cam_twist)."""
        with self._lock:
            self._dq = np.zeros(self.n_joints)
            self._limited = ()

    def set_gripper(self, closed: bool) -> None:
        """Open or close the fingers at once (kinematic); touching something counts."""
        with self._lock:
            self._check_open()
            self.model.set_gripper(bool(closed))
            touched = self.model.contacts(self._scene.body_names)
            self._last_contacts = tuple(sorted(touched))
            self._judge.add_contacts(touched)

    def set_joints(self, q_rad: np.ndarray) -> None:
        """Privileged (sim only): put the arm at ``q_rad`` (within the limits), no contacts
        recorded. For tests and tools."""
        q = np.asarray(q_rad, dtype=np.float64)
        if q.shape != (self.n_joints,) or not np.all(np.isfinite(q)):
            raise ValueError(f"set_joints: q_rad must be {self.n_joints} finite values, got {q}")
        with self._lock:
            m = self.model
            if np.any(q < m.q_lo) or np.any(q > m.q_hi):
                raise ValueError(f"set_joints: q_rad {q.tolist()} outside the joint limits")
            m.set_q(q)

    # ------------------------------------------------------------------ sensing

    def T_base_cam(self) -> np.ndarray:
        with self._lock:
            return self.model.T_base_tool() @ self.T_tool_cam

    def state(self) -> ArmState:
        with self._lock:
            self._check_open()
            T_tool = self.model.T_base_tool()
            return ArmState(
                t_s=self._t_s,
                q_rad=self.model.q.copy(),
                dq_rad_s=self._dq.copy(),
                T_base_tool=T_tool,
                T_base_cam=T_tool @ self.T_tool_cam,
                gripper_closed=self.model.gripper_rad > 0.0,
                in_collision=bool(self._last_contacts),
                contacts=self._last_contacts,
                limited=self._limited,
            )

    def _camera(self, camera: str) -> CameraModel:
        if camera not in self.cameras:
            raise ValueError(f"camera: expected one of {list(CAMERA_NAMES)}, got {camera!r}")
        return self.cameras[camera]

    def render(self, camera: str) -> Frame:
        """The current view of ``camera`` ("wrist" or "overhead"), stamped with sim time;
        ``pose_true`` is base -> cam_<camera>, ``index`` counts per camera."""
        cam = self._camera(camera)
        with self._lock:
            self._check_open()
            T = self.T_base_cam() if camera == "wrist" else self.T_base_overhead
            frame = cam.render(
                self.cid, T, self._light, stamp_s=self._t_s, index=self._index[camera]
            )
            self._index[camera] += 1
            return frame

    def render_at(
        self, T_base_cam: np.ndarray, camera: str = "wrist", *, with_depth: bool = True
    ) -> Frame:
        """Privileged (sim only): the view of ``camera``'s model from any pose, the scene as
        it is now (the arm is invisible). Its own ``index`` counter; live ones are untouched."""
        cam = self._camera(camera)
        T = check_transform(T_base_cam, "T_base_cam")
        with self._lock:
            self._check_open()
            frame = cam.render(
                self.cid,
                T,
                self._light,
                stamp_s=self._t_s,
                index=self._index_at,
                with_depth=with_depth,
            )
            self._index_at += 1
            return frame

    def judge(self) -> dict[str, Any]:
        """``status`` (running / reached / collision: sticky for the episode), ``lin_err_m``,
        ``rot_err`` (quaternion-difference norm), ``contacts``, ``t_s``."""
        with self._lock:
            out = self._judge.update(self.T_base_cam(), self._t_s).to_json()
            out["t_s"] = self._t_s
            return out

    # ------------------------------------------------------------------ lifetime

    def _check_open(self) -> None:
        if self._closed:
            raise ArmError("xarm6-sim: closed")

    def close(self) -> None:
        with self._lock:
            if not self._closed:
                self._closed = True
                pb.disconnect(physicsClientId=self.cid)

    def __enter__(self) -> XArmSim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
