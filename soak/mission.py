"""One soak mission: take off, fly to a start point, imagine-servo to the door, hold, land.

The mission is YAML like any other (validated by ``mission_skills.schema``) and flies
through the real parts, wired as ``i2s-flight mission`` wires them
(:func:`i2s_flight.app.fly._fly_async`): the ``mavlink`` autopilot (here through the fault
proxy), the ``zenoh_stream`` camera and the ``oracle`` foresight, each wrapped so the
injector can fail it, :class:`FlightRuntime` with the lockstep camera limit, and
``run_mission``. The differences: the Zenoh session is shared by all missions (a
long-lived companion app), and the flight log runs on the wall clock
(``time.monotonic``), the clock of the fault log and of the runtime's liveness checks.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from i2s_flight.app.flier import foresight_timeout_s
from i2s_flight.app.fly import LOCKSTEP_CAMERA_STALE_S
from i2s_flight.app.run_folder import RunFolder
from i2s_flight.app.runner import run_mission
from i2s_flight.app.runtime import FlightFault, FlightRuntime, LinkLost, RuntimeConfig
from i2s_flight.app.wiring import FlightEnv, build_camera, build_foresight, mount_of
from i2s_flight.autopilot import AutopilotError, open_autopilot
from i2s_flight.frame_clock import LockstepClock
from mission_skills.schema import Mission, parse_mission
from mission_skills.skill import SkillContext
from soak.inject import FaultTargets, Injector
from soak.schedule import Fault
from soak.wrappers import DelayedForesight, DropoutCamera

TAKEOFF_ALT_M = 1.2
FORESIGHT_TIMEOUT_S = 4.0
#: A mission that runs longer than this (wall) is cancelled: the soak must move on.
MISSION_WALL_LIMIT_S = 240.0
#: What the runtime uses in lockstep (as ``i2s-flight mission``): the invariants read it.
RUNTIME_CONFIG = RuntimeConfig(camera_stale_s=LOCKSTEP_CAMERA_STALE_S)
Vector = Sequence[float] | np.ndarray  # a position or direction; NED, or its (north, east)


SERVO_STEPS = """\
  - skill: hold
    duration_s: 1.0
  - skill: imagine_servo
    prompt: "cross the door"
    eps_phi: 650
    eps_p: 200
    subgoal_budget: 8
    servo_max_steps: 150
    timeout_s: 60
  - skill: hold
    duration_s: 1.0
"""


def _goto_step(ned_m: tuple[float, float] | None) -> str:
    """A ``goto`` step by (north, east) at 0.5 m/s, or nothing for None."""
    if ned_m is None:
        return ""
    return f"""  - skill: goto
    north_m: {ned_m[0]:.3f}
    east_m: {ned_m[1]:.3f}
    speed_m_s: 0.5
"""


def mission_yaml(
    index: int,
    *,
    app_url: str,
    endpoint: str,
    size: int,
    fps: float,
    goto_ned_m: tuple[float, float] | None,
    back_off_ned_m: tuple[float, float] | None = None,
    servo: bool = True,
) -> str:
    """The soak's door mission; ``goto_ned_m``: (north, east) to the start point, or None;
    ``back_off_ned_m``: (north, east) flown after the servo, before landing (away from the
    door's wall, a clear spot for the next take-off), or None. ``servo=False``: take off,
    goto, land (how the soak moves a vehicle clear of a wall)."""
    goto, back_off = _goto_step(goto_ned_m), _goto_step(back_off_ned_m)
    servo_steps = SERVO_STEPS if servo else ""
    return f"""\
name: soak_{index:03d}
vehicle:
  connection: {app_url}
  autopilot: mavlink
  connect_timeout_s: 15
foresight:
  backend: oracle
  options: {{timeout_s: {FORESIGHT_TIMEOUT_S}}}
safety:
  max_speed_xy_m_s: 0.5
  max_speed_up_m_s: 0.5
  max_speed_down_m_s: 0.5
  max_yaw_rate_rad_s: 0.8
  max_accel_m_s2: 1.5
  geofence_radius_m: 15.0
  min_alt_m: 0.3
  max_alt_m: 3.0
  fence_margin_m: 0.5
camera:
  backend: zenoh_stream
  width: {size}
  height: {size}
  fps: {fps:g}
  mount: {{pitch_up_deg: 0.0, offset_frd_m: [0.1, 0.0, 0.0]}}
  options: {{endpoint: "{endpoint}"}}
steps:
  - skill: takeoff
    alt_m: {TAKEOFF_ALT_M}
{goto}{servo_steps}{back_off}  - skill: land
"""


def start_point(
    rng: np.random.Generator, door_center_ned_m: np.ndarray, door_normal_ned: np.ndarray
) -> np.ndarray:
    """A start (north, east) on the clear corridor from the spawn (the origin) to 1 m in
    front of the door, up to half way along it, a little to either side."""
    normal = np.asarray(door_normal_ned, dtype=float)[:2]
    normal = normal / np.linalg.norm(normal)
    standoff = np.asarray(door_center_ned_m, dtype=float)[:2] - normal
    lateral = np.array([-normal[1], normal[0]])
    along = float(rng.uniform(0.0, 0.5))
    return along * standoff + float(rng.uniform(-0.25, 0.25)) * lateral


def in_front_of_wall_m(
    p_ned_m: Vector, door_center_ned_m: Vector, door_normal_ned: Vector
) -> float:
    """How far (north, east) ``p_ned_m`` stands in front of the door's wall plane, along the
    door's normal (negative: beyond it)."""
    normal = np.asarray(door_normal_ned, dtype=float)[:2]
    normal = normal / np.linalg.norm(normal)
    center = np.asarray(door_center_ned_m, dtype=float)[:2]
    return float(np.dot(center - np.asarray(p_ned_m, dtype=float)[:2], normal))


def launch_spot_ned_m(
    p_ned_m: Vector,
    door_center_ned_m: Vector,
    door_normal_ned: Vector,
    bounds_ned_m: tuple[tuple[float, float], tuple[float, float]] | None,
    clearance_m: float,
) -> np.ndarray:
    """The nearest (north, east) to ``p_ned_m`` at least ``clearance_m`` from the room's
    walls (``bounds_ned_m``: min and max, or None) and in front of the door's wall."""
    q = np.asarray(p_ned_m, dtype=float)[:2].copy()
    if bounds_ned_m is not None:
        lo = np.asarray(bounds_ned_m[0], dtype=float) + clearance_m
        hi = np.asarray(bounds_ned_m[1], dtype=float) - clearance_m
        q = np.clip(q, lo, np.maximum(lo, hi))
    short = clearance_m - in_front_of_wall_m(q, door_center_ned_m, door_normal_ned)
    if short > 0.0:
        normal = np.asarray(door_normal_ned, dtype=float)[:2]
        q = q - short * normal / np.linalg.norm(normal)
    return q


@dataclass
class MissionResult:
    index: int
    name: str
    run_dir: str
    outcome: str  # ok | failed | link_lost | error
    failure: str = ""
    safe_end: str = ""
    runtime_faults: list[str] = field(default_factory=list)
    setpoints_sent: int = 0
    t_start_wall: float = math.nan
    t_end_wall: float = math.nan

    def to_json(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass
class SoakEnv:
    """What every mission shares: the Zenoh session, the app's MAVLink URL, the faults."""

    session: Any
    app_url: str
    targets: FaultTargets


async def fly_mission(
    index: int,
    text: str,
    plan: list[Fault],
    env: SoakEnv,
    run: RunFolder,
    injector: Injector,
    deadline_wall: float = math.inf,
) -> MissionResult:
    """Fly ``text`` with ``plan`` injected beside it; never raises for a flight failure.
    At ``deadline_wall`` (monotonic) the mission is aborted as Ctrl-C would: hold, land."""
    mission = parse_mission(text, source=str(run.path / "mission.yaml"))
    assert isinstance(mission, Mission)
    (run.path / "mission.yaml").write_text(text)
    flightlog = run.open_log(clock=time.monotonic)
    injector.flightlog = flightlog
    result = MissionResult(
        index, mission.name, str(run.path), "error", t_start_wall=time.monotonic()
    )
    limits = mission.limits
    flightlog.event(
        "soak: mission",
        index=index,
        limits=limits,
        camera_stale_s=RUNTIME_CONFIG.camera_stale_s,
        heartbeat_lost_s=RUNTIME_CONFIG.heartbeat_lost_s,
        plan=[f.to_json() for f in plan],
    )
    # Every acknowledgement at real time (a paced lockstep clock): the autopilot's
    # offboard-loss timer (sim time) then sees the 20 Hz wall-clock setpoint stream as a
    # real autopilot would.
    ap = open_autopilot(mission.vehicle.autopilot, env.app_url, clock=LockstepClock())
    camera = foresight = None
    flight_env = FlightEnv(session=env.session, simulated=True, lockstep=True)
    side: asyncio.Task[None] | None = None
    try:
        await ap.connect(timeout_s=mission.vehicle.connect_timeout_s)
        await ap.wait_ready(timeout_s=mission.vehicle.connect_timeout_s)
        flightlog.event("connected", url=env.app_url, autopilot=ap.name)
        camera = DropoutCamera(build_camera(mission, flight_env), env.targets.camera)
        await camera.start()
        inner = await asyncio.to_thread(build_foresight, mission, flight_env)  # may query
        assert inner is not None
        foresight = DelayedForesight(inner, env.targets.foresight)
        T_body_cam = mount_of(mission.camera).T_body_cam
        rt = FlightRuntime(ap, camera, limits, flightlog, RUNTIME_CONFIG, T_body_cam=T_body_cam)
        ctx = SkillContext(
            rt=rt,
            camera=camera,
            foresight=foresight,
            flightlog=flightlog,
            run=None,
            T_body_cam=T_body_cam,
            seed=index,
            foresight_timeout_s=foresight_timeout_s(mission),
        )
        side = asyncio.create_task(
            _faults_then_deadline(injector, plan, result.t_start_wall, rt, deadline_wall),
            name="soak-faults",
        )
        try:
            report = await asyncio.wait_for(
                rt.run(lambda rt: run_mission(mission, ctx)), MISSION_WALL_LIMIT_S
            )
            result.outcome = "ok" if report.ok else "failed"
            result.failure, result.safe_end = report.failure, report.safe_end
        except LinkLost as e:
            result.outcome, result.failure = "link_lost", str(e)
        result.runtime_faults = [str(f) for f in rt.faults]
        result.setpoints_sent = rt.stream.sent
    except (FlightFault, AutopilotError, TimeoutError, RuntimeError, ValueError, KeyError) as e:
        result.outcome, result.failure = "error", f"{type(e).__name__}: {e}"
        flightlog.fault(f"soak: mission error: {type(e).__name__}: {e}")
    finally:
        if side is not None:
            side.cancel()
            await asyncio.gather(side, return_exceptions=True)
        env.targets.clear_all()
        for part in (foresight, camera):
            if part is not None:
                try:
                    await part.close()
                except Exception as e:  # closing must not hide the flight's result
                    flightlog.event(f"close failed: {type(e).__name__}: {e}")
        await ap.close()
        result.t_end_wall = time.monotonic()
        flightlog.event("mission ended", outcome=result.outcome, failure=result.failure)
        injector.flightlog = None
        await asyncio.to_thread(flightlog.close)  # drains the writer thread, fsyncs
    return result


async def _faults_then_deadline(
    injector: Injector, plan: list[Fault], t0_wall: float, rt: FlightRuntime, deadline_wall: float
) -> None:
    async def abort_at_deadline() -> None:
        if math.isfinite(deadline_wall):
            await asyncio.sleep(max(0.0, deadline_wall - time.monotonic()))
            rt.abort("soak: time is up")

    await asyncio.gather(injector.run(plan, t0_wall), abort_at_deadline())
