"""A kinematic camera for closed-loop tests and benchmarks: no dynamics, no autopilot.

The camera (or a level multirotor carrying it) moves by integrating the commanded twist over
one control period exactly (SE(3) exponential of a constant twist), then a renderer draws the
new view. ``render(T_world_cam) -> (rgb uint8 HxWx3, depth_m float32 HxW)``: the SITL door
world (:func:`door_scene`, PyBullet) or any other, e.g. the numpy ``TexturedRoom``.

Twists are taken in their frame: "camera" (6 DoF, applied to the camera) or "body_frd" (4 DoF:
velocity and yaw rate of the level body, applied to ``T_world_body = T_world_cam T_body_cam^-1``
and carried to the camera through the mount).

It lives with the simulator (it renders the SITL's door world) so that tests and benchmarks
share one public module; the core (``i2s_flight``) never imports it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from i2s_flight.frames import invert_transform, make_transform, matrix_to_quat
from i2s_flight.frames import rotation_angle_deg as rotation_angle_deg  # re-exported
from i2s_flight.frames import rotvec_to_matrix as so3_exp  # re-exported under its old name
from i2s_flight.frames import se3_exp as se3_exp  # re-exported
from i2s_flight.servo.base import CONTROLLERS, Controller, ServoObservation, ServoOutput
from i2s_flight.servo.convergence import ConvergenceMonitor, ServoStatus
from i2s_flight.servo.dof import DofSpec
from i2s_flight.servo.photometric import photometric_error
from i2s_flight.types import Frame, Intrinsics, Pose, Twist

RenderFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


@dataclass
class KinematicCamera:
    """A free camera at ``T_world_cam``; :meth:`apply` integrates a twist over ``dt_s``."""

    render: RenderFn
    intrinsics: Intrinsics
    T_world_cam: np.ndarray
    dt_s: float = 0.1
    T_body_cam: np.ndarray | None = None
    stamp_s: float = 0.0
    index: int = 0
    world_frame: str = "world"

    def __post_init__(self) -> None:
        self.T_world_cam = np.array(self.T_world_cam, dtype=np.float64)

    def frame(self) -> Frame:
        rgb, depth = self.render(self.T_world_cam)
        pose = Pose(
            self.T_world_cam[:3, 3],
            matrix_to_quat(self.T_world_cam[:3, :3]),
            parent=self.world_frame,
            child="camera",
        )
        return Frame(
            rgb, self.stamp_s, self.intrinsics, index=self.index, pose_true=pose, depth_m=depth
        )

    def apply(self, twist: Twist) -> None:
        xi = twist.as_vector() * self.dt_s
        if not np.all(np.isfinite(xi)):
            raise ValueError(f"KinematicCamera.apply: non-finite twist {twist}")
        if twist.frame == "camera":
            self.T_world_cam = self.T_world_cam @ se3_exp(xi)
        elif twist.frame == "body_frd":
            if self.T_body_cam is None:
                raise ValueError("KinematicCamera.apply: a body_frd twist needs T_body_cam")
            T_world_body = self.T_world_cam @ invert_transform(self.T_body_cam)
            self.T_world_cam = T_world_body @ se3_exp(xi) @ self.T_body_cam
        else:
            raise ValueError(f"KinematicCamera.apply: cannot apply a {twist.frame!r} twist")
        self.stamp_s += self.dt_s
        self.index += 1


@dataclass
class EpisodeResult:
    converged: bool
    steps: int
    pe_start: float
    pe_final: float
    pe_min: float
    trans_err_m: float
    rot_err_deg: float
    step_time_s: list[float] = field(default_factory=list)
    pe_trace: list[float] = field(default_factory=list)


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    d = invert_transform(T_a) @ T_b
    return float(np.linalg.norm(d[:3, 3])), rotation_angle_deg(d[:3, :3])


def run_episode(
    controller: Controller,
    cam: KinematicCamera,
    goal_rgb: np.ndarray,
    T_world_goal: np.ndarray,
    pe_threshold: float,
    max_steps: int = 150,
    seed: int = 0,
    patience: int = 40,
) -> EpisodeResult:
    """Servo ``cam`` to ``goal_rgb`` until PE < ``pe_threshold`` (converged), ``max_steps``
    steps, or the shared :class:`ConvergenceMonitor` calls it diverged (no 1 % progress in
    ``patience`` steps, or PE over 3x its best)."""
    controller.reset(seed)
    monitor = ConvergenceMonitor(threshold=pe_threshold, window=patience)
    cur = cam.frame()
    prev: Frame | None = None
    pe0 = photometric_error(cur.rgb, goal_rgb)
    pe, pe_min, steps = pe0, pe0, 0
    times: list[float] = []
    trace = [pe0]
    status = monitor.update(pe0)
    while status is ServoStatus.RUNNING and steps < max_steps:
        out = controller.step(ServoObservation(current=cur, goal_rgb=goal_rgb, previous=prev))
        times.append(out.timings_s.get("total", 0.0))
        cam.apply(out.twist)
        prev, cur = cur, cam.frame()
        pe = photometric_error(cur.rgb, goal_rgb)
        pe_min = min(pe_min, pe)
        trace.append(pe)
        steps += 1
        status = monitor.update(pe)
    te, re = pose_error(T_world_goal, cam.T_world_cam)
    converged = status is ServoStatus.CONVERGED
    return EpisodeResult(converged, steps, pe0, pe, pe_min, te, re, times, trace)


def random_offset(
    rng: np.random.Generator,
    max_trans_m: float,
    max_rot_deg: float,
    axis: np.ndarray | None = None,
    min_fraction: float = 0.2,
) -> np.ndarray:
    """A 4x4 offset "up to" ``max_trans_m`` and ``max_rot_deg``: a random direction with a
    length uniform in [min_fraction, 1] * max_trans_m, and a rotation about a random axis (or
    ``axis``) by an angle uniform in [min_fraction, 1] * max_rot_deg, of random sign."""
    d = rng.normal(size=3)
    d /= np.linalg.norm(d)
    t = d * max_trans_m * rng.uniform(min_fraction, 1.0)
    if axis is None:
        ax = rng.normal(size=3)
        ax /= np.linalg.norm(ax)
    else:
        ax = np.asarray(axis, dtype=np.float64) / np.linalg.norm(axis)
    ang = np.radians(max_rot_deg) * rng.uniform(min_fraction, 1.0) * rng.choice([-1.0, 1.0])
    return make_transform(so3_exp(ax * ang), t)


def body_offset(
    T_world_cam: np.ndarray,
    T_body_cam: np.ndarray,
    rng: np.random.Generator,
    max_trans_m: float,
    max_yaw_deg: float,
    min_fraction: float = 0.2,
) -> np.ndarray:
    """The camera pose after moving a level body by an offset a multirotor can undo:
    translation (body frame) and yaw about body z (down)."""
    off = random_offset(rng, max_trans_m, max_yaw_deg, np.array([0.0, 0.0, 1.0]), min_fraction)
    return T_world_cam @ invert_transform(T_body_cam) @ off @ T_body_cam


@dataclass
class DoorScene:
    """The SITL door world (PyBullet DIRECT) with a goal view in front of the door."""

    render: RenderFn
    intrinsics: Intrinsics
    T_world_goal: np.ndarray  # T_ned_cam of the goal view
    T_body_cam: np.ndarray
    close: Callable[[], None]


def door_scene(seed: int = 0, size: int = 128, standoff_m: float = 1.2) -> DoorScene:
    """The camera of a level multirotor ``standoff_m`` in front of the door, centred on it.

    Imports PyBullet (lazily: the rest of this module needs only numpy). Call ``close()``
    when done.
    """
    import pybullet as pb

    from i2s_flight.frames import CameraMount
    from sitl.camera import CameraRenderer, CameraSpec, T_ned_cam
    from sitl.world import build_world

    client = pb.connect(pb.DIRECT)
    world = build_world("door-easy", seed, client)
    door = world.door
    assert door is not None
    mount = CameraMount()
    spec = CameraSpec(width=size, height=size, mount=mount)
    renderer = CameraRenderer(world, spec)
    # Body position such that the camera sits standoff_m in front of the door centre.
    p_cam = door.center_ned_m - standoff_m * np.asarray(door.normal_ned, dtype=np.float64)
    p_body = p_cam - np.asarray(mount.offset_frd_m)
    T_goal = T_ned_cam(p_body, np.array([1.0, 0.0, 0.0, 0.0]), mount)

    def close() -> None:
        pb.disconnect(client)

    return DoorScene(renderer.render, spec.intrinsics, T_goal, mount.T_body_cam, close)


# --- closed-loop trials shared by tests/core/test_closed_loop.py and benchmarks/closed_loop.py ---

# Convergence threshold: the authors' PyBullet code stops a servo run at PE <= 650 (method.md);
# our world is PyBullet too. (RTVS/DeepMPCVS used 500 and DFVS 100 on other renderers; PE
# depends on texture contrast, so a PyBullet number is the consistent one here.)
PE_THRESHOLD = 650.0
CONTROLLER_NAMES = ("rtvs", "ibvs", "lm", "photometric", "cam-axis")


@dataclass(frozen=True)
class TrialSpec:
    """Random start offsets "up to" (max_trans_m, max_rot_deg) around the goal view.

    ``dof`` "camera6": any rigid offset of the camera; "multirotor4": what a level multirotor
    can undo (body translation + yaw).
    """

    dof: str = "camera6"
    n_episodes: int = 20
    max_trans_m: float = 0.5
    max_rot_deg: float = 15.0
    pe_threshold: float = PE_THRESHOLD
    max_steps: int = 150
    dt_s: float = 0.1
    offsets_seed: int = 2024


class ProjectedTo4Dof:
    """A camera-frame (6-DoF) controller flown by a multirotor: its camera twist is projected
    on the 4 DoF by least squares (``pinv(J) v_cam``). The baseline for controllers that do not
    take a :class:`DofSpec` yet; RTVS solves in the 4 DoF instead."""

    def __init__(self, inner: Controller, dof: DofSpec) -> None:
        self.inner, self.dof = inner, dof
        self.name = f"{inner.name}+proj4"

    def reset(self, seed: int | None = None) -> None:
        self.inner.reset(seed)

    def step(self, obs: ServoObservation) -> ServoOutput:
        out = self.inner.step(obs)
        if out.twist.frame == "body_frd":
            return out
        q = self.dof.project_camera_twist(out.twist.as_vector())
        return replace(out, twist=self.dof.to_twist(q))


def make_controller(name: str, dof: DofSpec, **kwargs: object) -> tuple[Controller, str]:
    """The registered controller for ``dof``: given the DofSpec if it takes one ("native"),
    else (4 DoF) wrapped in :class:`ProjectedTo4Dof` ("projected")."""
    import i2s_flight.servo  # noqa: F401  (importing the package registers every controller)

    if dof.kind == "camera6":
        return CONTROLLERS.create(name, **kwargs), "native"
    try:
        return CONTROLLERS.create(name, dof=dof, **kwargs), "native"
    except TypeError:
        return ProjectedTo4Dof(CONTROLLERS.create(name, **kwargs), dof), "projected"


def start_poses(scene: DoorScene, spec: TrialSpec) -> list[np.ndarray]:
    rng = np.random.default_rng(spec.offsets_seed)
    out = []
    for _ in range(spec.n_episodes):
        if spec.dof == "camera6":
            off = random_offset(rng, spec.max_trans_m, spec.max_rot_deg)
            out.append(scene.T_world_goal @ off)
        else:
            out.append(
                body_offset(
                    scene.T_world_goal, scene.T_body_cam, rng, spec.max_trans_m, spec.max_rot_deg
                )
            )
    return out


def run_trials(
    scene: DoorScene, name: str, spec: TrialSpec, **kwargs: object
) -> tuple[list[EpisodeResult], str]:
    """Every start pose of ``spec``, one episode each (controller seeded by the episode)."""
    dof = DofSpec.camera6() if spec.dof == "camera6" else DofSpec.multirotor4(scene.T_body_cam)
    goal_rgb, _ = scene.render(scene.T_world_goal)
    results = []
    mode = "native"
    for k, T0 in enumerate(start_poses(scene, spec)):
        ctrl, mode = make_controller(name, dof, **kwargs)
        cam = KinematicCamera(
            scene.render, scene.intrinsics, T0, spec.dt_s, T_body_cam=scene.T_body_cam,
            world_frame="ned",
        )  # fmt: skip
        results.append(
            run_episode(
                ctrl, cam, goal_rgb, scene.T_world_goal, spec.pe_threshold, spec.max_steps, k
            )
        )
    return results, mode


def summarise(label: str, results: list[EpisodeResult]) -> str:
    ok = [r for r in results if r.converged]
    steps = np.median([r.steps for r in ok]) if ok else float("nan")
    te = np.median([r.trans_err_m for r in ok]) * 100 if ok else float("nan")
    re = np.median([r.rot_err_deg for r in ok]) if ok else float("nan")
    t_ms = np.median([t for r in results for t in r.step_time_s]) * 1e3 if results else 0.0
    return (
        f"{label:<28} {len(ok):>2}/{len(results):<2}  median steps {steps:5.1f}  "
        f"final err {te:4.1f} cm {re:4.2f} deg  step {t_ms:5.1f} ms"
    )
