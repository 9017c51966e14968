"""Cost of one servo step, stage by stage, against the bare DIS-MEDIUM flow.

For each image size (256x256 and 128x128) and each controller, prints the median time of
the stages (flow current -> goal, depth incl. the flow current -> previous, interaction
matrix, optimisation) and of the whole step, and the ratio whole step / bare DIS-MEDIUM
flow measured in the same run on the same images.

Views are rendered by the PyBullet door world (``sitl.world`` + ``sitl.camera``) when they
import, else by the numpy textured room of :mod:`i2s_flight.servo.synthetic`.

    python benchmarks/servo_step.py [--reps 30] [--scene auto|sitl|synthetic] [--threads N]
        [--json PATH]
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import sys
import time
from collections.abc import Callable
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make ``benchmarks`` importable
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import cv2
import numpy as np
from rich.console import Console
from rich.table import Table

from benchmarks.metrics import Metric, add_json_option, write_json
from i2s_flight.flow import make_flow
from i2s_flight.servo.base import CONTROLLERS, ServoObservation
from i2s_flight.servo.synthetic import TexturedRoom, pose_from_motion
from i2s_flight.types import Frame, Intrinsics

STAGES = ("flow", "depth", "interaction", "optimisation", "total")
CONTROLLER_MODULES = ("ibvs", "photometric", "cam_axis", "rtvs")
# Camera motions in the current camera frame (x right, y down, z forward): m, rad.
PREVIOUS_MOTION = (np.array([0.0, 0.0, -0.03]), np.zeros(3))
GOAL_MOTION = (np.array([0.04, -0.02, 0.15]), np.array([0.0, 0.03, 0.0]))

Renderer = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def load_controllers() -> list[tuple[str, str, dict[str, object]]]:
    """(label, registered name, options): defaults, plus the flow controllers with the sim's
    depth (no second flow: what the rest of the step costs beyond one flow)."""
    for mod in CONTROLLER_MODULES:
        with contextlib.suppress(ImportError):  # e.g. rtvs not written yet
            importlib.import_module(f"i2s_flight.servo.{mod}")
    out: list[tuple[str, str, dict[str, object]]] = []
    for n in ("ibvs", "lm", "photometric", "cam-axis", "rtvs"):
        if n in CONTROLLERS:
            out.append((n, n, {}))
            if n in ("ibvs", "lm", "rtvs"):
                out.append((f"{n} (true depth)", n, {"depth": "true"}))
    opts = door_mission_options()
    if opts is not None:
        out.append((DOOR_MISSION_LABEL, "rtvs", {"dof": "multirotor4", **opts}))
    return out


DOOR_MISSION_LABEL = "rtvs (door_cross.yaml)"


def door_mission_options() -> dict[str, object] | None:
    """The shipped door mission's RTVS options (what ``make fly`` servoes with)."""
    from mission_skills.schema import MISSIONS_DIR, load_mission

    try:
        mission = load_mission(MISSIONS_DIR / "door_cross.yaml")
    except (OSError, ValueError):
        return None
    for step in getattr(mission, "steps", []):
        if getattr(step, "skill", None) == "imagine_servo" and step.controller == "rtvs":
            return dict(step.controller_options)
    return None


def mission_step_inputs(T_body_cam: np.ndarray) -> dict[str, object]:
    """What the skill hands the mission's RTVS in flight (mission_skills.servo_inputs): a
    1 deg pitch to take out, 3 cm of camera motion since the depth's past frame, a velocity."""
    from i2s_flight.frames import euler_to_matrix
    from i2s_flight.servo.attitude import goal_tilt_rotation

    R_lb = euler_to_matrix(0.0, np.radians(1.0), 0.0)
    return {
        "R_level_body": R_lb,
        "R_cur_goal": goal_tilt_rotation(R_lb, np.eye(3), T_body_cam[:3, :3]),
        "R_prev_cur": np.eye(3),
        "c_prev_in_cur_m": np.array([0.0, 0.0, -0.03]),
        "q_now": np.array([0.2, 0.0, 0.0, 0.0]),
    }


def sitl_scene(size: int) -> tuple[Renderer, Intrinsics, np.ndarray, Callable[[], None]]:
    """The door world's camera 2.5 m in front of the door (raises ImportError without sitl)."""
    import pybullet as pb

    from i2s_flight.frames import CameraMount
    from sitl.camera import CameraRenderer, CameraSpec, T_ned_cam
    from sitl.world import build_world

    client = pb.connect(pb.DIRECT)
    world = build_world("door-easy", 1, client)
    assert world.door is not None
    mount = CameraMount()
    spec = CameraSpec(width=size, height=size, mount=mount)
    renderer = CameraRenderer(world, spec)
    p_cam = world.door.center_ned_m - 2.5 * np.asarray(world.door.normal_ned, dtype=np.float64)
    T0 = T_ned_cam(p_cam - np.asarray(mount.offset_frd_m), np.array([1.0, 0.0, 0.0, 0.0]), mount)
    return renderer.render, spec.intrinsics, T0, lambda: pb.disconnect(client)


def synthetic_scene(size: int) -> tuple[Renderer, Intrinsics, np.ndarray, Callable[[], None]]:
    K = Intrinsics.from_fov(size, size, 60.0)
    room = TexturedRoom(seed=1, lo_m=(-1.5, -1.2, -1.0), hi_m=(1.5, 1.2, 3.5))
    return (lambda T: room.render(T, K)), K, np.eye(4), lambda: None


def observation(scene: str, size: int) -> tuple[ServoObservation, str]:
    if scene in ("auto", "sitl"):
        try:
            render, K, T0, close = sitl_scene(size)
            used = "sitl door world (PyBullet TinyRenderer)"
        except ImportError:
            if scene == "sitl":
                raise
            render, K, T0, close = synthetic_scene(size)
            used = "synthetic textured room (numpy)"
    else:
        render, K, T0, close = synthetic_scene(size)
        used = "synthetic textured room (numpy)"
    try:
        rgb, depth = render(T0)
        prev_rgb, _ = render(T0 @ pose_from_motion(*PREVIOUS_MOTION))
        goal_rgb, _ = render(T0 @ pose_from_motion(*GOAL_MOTION))
    finally:
        close()
    current = Frame(rgb, 0.1, K, index=1, depth_m=depth)
    previous = Frame(prev_rgb, 0.0, K, index=0)
    return ServoObservation(current, goal_rgb, previous=previous), used


def bench_size(
    size: int, names: list[tuple[str, str, dict[str, object]]], reps: int, scene: str
) -> tuple[Table, str, list[Metric]]:
    """Round-robin: each repetition times the bare flow and one step of every controller, so
    a load that comes and goes (the machine is shared) weighs on all rows alike."""
    obs, used = observation(scene, size)
    dis = make_flow("dis", preset="medium")
    from i2s_flight.frames import CameraMount

    extra = {DOOR_MISSION_LABEL: mission_step_inputs(CameraMount().T_body_cam)}
    ctrls = []
    for label, name, kw in names:
        ctrl = CONTROLLERS.create(name, **kw)
        ctrl.reset(seed=0)
        ctrl.step(obs, **extra.get(label, {}))  # warm up
        ctrls.append((label, ctrl))
    dis(obs.current.rgb, obs.goal_rgb)
    bare_s: list[float] = []
    rows: dict[str, list[dict[str, float]]] = {label: [] for label, _ in ctrls}
    for _ in range(reps):
        t = time.perf_counter()
        dis(obs.current.rgb, obs.goal_rgb)
        bare_s.append(time.perf_counter() - t)
        for label, ctrl in ctrls:
            rows[label].append(ctrl.step(obs, **extra.get(label, {})).timings_s)
    bare = 1e3 * float(np.median(bare_s))
    table = Table(
        title=f"{size}x{size}: median ms per step ({reps} reps); bare DIS-MEDIUM {bare:.2f} ms"
    )
    table.add_column("controller", no_wrap=True)
    for s in STAGES:
        table.add_column(s, justify="right", no_wrap=True)
    table.add_column("total / DIS", justify="right", no_wrap=True)
    table.add_row("bare DIS-MEDIUM", f"{bare:.2f}", "", "", "", f"{bare:.2f}", "1.00")
    bare_name = f"bare DIS-MEDIUM, {size} px"
    metrics = [Metric(bare_name, bare, "ms")]
    for label, _ in ctrls:
        med = {s: 1e3 * float(np.median([r[s] for r in rows[label]])) for s in STAGES}
        table.add_row(label, *(f"{med[s]:.2f}" for s in STAGES), f"{med['total'] / bare:.2f}")
        metrics.append(Metric(f"{label} step, {size} px", med["total"], "ms", ref=bare_name))
    return table, used, metrics


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--reps", type=int, default=30)
    ap.add_argument("--scene", choices=("auto", "sitl", "synthetic"), default="auto")
    ap.add_argument(
        "--threads", type=int, default=None, help="cv2.setNumThreads (default: OpenCV's)"
    )
    ap.add_argument("--sizes", type=int, nargs="+", default=[256, 128])
    add_json_option(ap)
    args = ap.parse_args()
    if args.threads is not None:
        cv2.setNumThreads(args.threads)
    console = Console(width=120)
    names = load_controllers()
    metrics: list[Metric] = []
    for size in args.sizes:
        table, used, size_metrics = bench_size(size, names, args.reps, args.scene)
        metrics += size_metrics
        console.print(table)
        console.print(f"views: {used}; OpenCV threads: {cv2.getNumThreads()}\n")
    console.print(
        "Stages: flow = F(current, goal); depth = depth proxy incl. F(current, previous) "
        "(defaults: ibvs/lm 'dfvs', rtvs 'rtvs', photometric 'constant'); total includes "
        "input checks and the photometric error."
    )
    write_json(
        args.json,
        "servo_step",
        metrics,
        reps=args.reps,
        views=used,
        cv2_threads=cv2.getNumThreads(),
    )


if __name__ == "__main__":
    main()
