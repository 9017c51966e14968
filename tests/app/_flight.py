"""Fly a mission in-process against the real SITL shim, the way ``i2s-flight mission`` does.

The parts are the real ones, built through the same registries and wiring as
``i2s_flight.app.fly``: the ``mavlink`` autopilot over UDP, the ``zenoh_stream`` camera,
the foresight from ``wiring.build_foresight``, :class:`FlightRuntime` and
``run_mission``. The difference: the flight log runs on the wall clock
(``time.monotonic``, the clock of the runtime's liveness checks and of the camera), so
tests can compare log records with the moment they broke something.

Ports: MAVLink instances 150-179 and Zenoh TCP 17800-17899 belong to tests/app.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable, Coroutine, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from i2s_flight.app.flier import foresight_timeout_s
from i2s_flight.app.flightlog import FlightLog, read_log
from i2s_flight.app.runner import MissionReport, run_mission
from i2s_flight.app.runtime import FlightFault, FlightRuntime, RuntimeConfig
from i2s_flight.app.wiring import FlightEnv, build_camera, build_foresight, mount_of
from i2s_flight.autopilot import AutopilotError, open_autopilot
from i2s_flight.camera.base import Camera
from i2s_flight.foresight.base import FORESIGHTS, Observation, Subgoal
from i2s_flight.link.config import ZenohSettings, open_session
from mission_skills.schema import Mission, parse_mission
from mission_skills.skill import SkillContext
from sitl.camera import CameraSpec
from sitl.sim import SimConfig, Simulator

VEHICLE = "uav5"
CAMERA = "front"


def check_ports(instance: int, zenoh_port: int | None = None) -> None:
    assert 150 <= instance <= 179, f"tests/app owns MAVLink instances 150-179, got {instance}"
    assert zenoh_port is None or 17800 <= zenoh_port <= 17899, zenoh_port


def api_url(instance: int) -> str:
    """Where the app listens for the shim of ``instance`` (PX4 SITL numbering)."""
    return f"udpin://0.0.0.0:{14540 + instance}"


@contextmanager
def running_sim(
    instance: int,
    *,
    zenoh_port: int | None = None,
    world: str = "door-easy",
    speed: float = 3.0,
    size: int = 64,
    camera_rate_hz: float = 15.0,
    seed: int = 1,
) -> Iterator[Simulator]:
    """The shim in a background thread of this process; a camera on Zenoh if a port is given."""
    check_ports(instance, zenoh_port)
    sim = Simulator(
        SimConfig(
            world=world,
            seed=seed,
            instance=instance,
            speed=speed,
            vehicle_name=VEHICLE,
            camera=CameraSpec(name=CAMERA, width=size, height=size, rate_hz=camera_rate_hz)
            if zenoh_port is not None
            else None,
            zenoh_endpoint=f"tcp/127.0.0.1:{zenoh_port}" if zenoh_port is not None else None,
        )
    )
    sim.start()
    try:
        yield sim
    finally:
        sim.stop()
        assert sim.error is None, f"the simulator loop died: {sim.error!r}"


def mission_yaml(
    steps: str,
    *,
    instance: int,
    zenoh_port: int | None = None,
    foresight: str = "",
    size: int = 64,
    name: str = "app_test",
) -> str:
    """A small mission for the shim of ``instance``; ``steps`` is the YAML list, indented."""
    endpoint = f"tcp/127.0.0.1:{zenoh_port}" if zenoh_port is not None else "tcp/127.0.0.1:7447"
    return f"""\
name: {name}
vehicle:
  connection: {api_url(instance)}
  autopilot: mavlink
  connect_timeout_s: 15
{foresight}
safety:
  max_speed_xy_m_s: 0.5
  max_alt_m: 3.0
camera:
  backend: zenoh_stream
  width: {size}
  height: {size}
  fps: 15
  options: {{vehicle: {VEHICLE}, camera: {CAMERA}, endpoint: "{endpoint}"}}
steps:
{steps}"""


# --- test foresights, registered by name like any backend --------------------------------


class EchoForesight:
    """Imagines the current view shifted a few pixels sideways: a valid, reachable subgoal
    that keeps the servo busy (with a tiny ``eps_phi`` it never converges)."""

    name = "test-echo"
    privileged = False

    def __init__(self, shift_px: int = 2) -> None:
        self.shift_px = shift_px
        self.calls = 0

    def reset(self) -> None:
        self.calls = 0

    async def imagine(self, observation: Observation, prompt: str) -> Subgoal:
        self.calls += 1
        rgb = np.roll(observation.rgb, self.shift_px, axis=1)
        return Subgoal(np.ascontiguousarray(rgb), observation.frame.stamp_s, self.name)

    async def close(self) -> None:
        pass


class NeverForesight:
    """A foresight that never answers (a hung model server); it records that it was
    cancelled and closed, as the Foresight contract asks of the caller."""

    name = "test-never"
    privileged = False
    built: list[NeverForesight] = []

    def __init__(self) -> None:
        self.started = 0
        self.cancelled = 0
        self.closed = False
        NeverForesight.built.append(self)

    def reset(self) -> None:
        pass

    async def imagine(self, observation: Observation, prompt: str) -> Subgoal:
        self.started += 1
        try:
            await asyncio.Event().wait()
        except asyncio.CancelledError:
            self.cancelled += 1
            raise
        raise AssertionError("unreachable")

    async def close(self) -> None:
        self.closed = True


for _name, _cls in (("test-echo", EchoForesight), ("test-never", NeverForesight)):
    if _name not in FORESIGHTS:
        FORESIGHTS.register(_name)(_cls)


# --- the in-process flight --------------------------------------------------------------


@dataclass
class Flight:
    mission: Mission
    report: MissionReport | None
    rt: FlightRuntime
    log_path: Path
    camera: Camera | None
    foresight: Any
    progress: list[tuple[float, dict[str, Any]]] = field(default_factory=list)
    error: BaseException | None = None

    def records(self, *kinds: str) -> list[dict[str, Any]]:
        return read_log(self.log_path, kinds or None)

    def setpoints(self) -> list[dict[str, Any]]:
        return self.records("setpoint")

    def first_progress(self, **match: Any) -> float:
        """Wall time of the first progress call with these fields."""
        for t, kw in self.progress:
            if all(kw.get(k) == v for k, v in match.items()):
                return t
        raise AssertionError(f"no progress {match}; saw {[kw for _, kw in self.progress][-5:]}")


Chaos = Callable[[Flight], Coroutine[Any, Any, None]]


async def fly(
    text: str,
    tmp_path: Path,
    *,
    chaos: Chaos | None = None,
    config: RuntimeConfig | None = None,
    timeout_s: float = 90.0,
) -> Flight:
    """Validate ``text``, connect like the CLI does, run the mission; ``chaos(flight)``
    runs beside it (to stop the camera, kill the link, ...). Errors out of the runtime
    (LinkLost) end up in ``Flight.error``."""
    mission = parse_mission(text, source=str(tmp_path / "mission.yaml"))
    log_path = tmp_path / "flight.jsonl"
    flightlog = FlightLog(log_path, clock=time.monotonic, fsync_every=0)
    ap = open_autopilot(mission.vehicle.autopilot, mission.vehicle.connection or "")
    endpoint = str(mission.camera.options.get("endpoint"))
    session = open_session(ZenohSettings.client(endpoint))
    env = FlightEnv(session=session, vehicle=VEHICLE, camera=CAMERA, simulated=True)
    camera: Camera | None = None
    foresight = None
    try:
        await ap.connect(timeout_s=mission.vehicle.connect_timeout_s)
        await ap.wait_ready(timeout_s=mission.vehicle.connect_timeout_s)
        camera = build_camera(mission, env)
        await camera.start()
        foresight = build_foresight(mission, env)
        rt = FlightRuntime(ap, camera, mission.limits, flightlog, config or RuntimeConfig())
        flight = Flight(mission, None, rt, log_path, camera, foresight)

        def progress(**kw: Any) -> None:
            flight.progress.append((time.monotonic(), kw))

        ctx = SkillContext(
            rt=rt,
            camera=camera,
            foresight=foresight,
            flightlog=flightlog,
            run=None,
            T_body_cam=mount_of(mission.camera).T_body_cam,
            seed=1,
            foresight_timeout_s=foresight_timeout_s(mission),
            progress=progress,
        )

        async def main(rt: FlightRuntime) -> MissionReport:
            if chaos is None:
                return await run_mission(mission, ctx)
            side = asyncio.create_task(chaos(flight), name="chaos")
            try:
                return await run_mission(mission, ctx)
            finally:
                if not side.done():
                    side.cancel()
                await asyncio.gather(side, return_exceptions=True)
                error = None if side.cancelled() else side.exception()
                if error is not None:
                    raise error

        try:
            flight.report = await asyncio.wait_for(rt.run(main), timeout_s)
        except (FlightFault, AutopilotError) as e:  # LinkLost and friends: the test looks at them
            flight.error = e
        return flight
    finally:
        for part in (foresight, camera):
            if part is not None:
                await part.close()
        await ap.close()
        session.close()
        flightlog.close()


async def wait_for(
    cond: Callable[[], bool], timeout_s: float, what: str, poll_s: float = 0.02
) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
        await asyncio.sleep(poll_s)


def vec(cmd: dict[str, Any]) -> np.ndarray:
    """A logged command as [forward, right, down, yaw rate] (NaN for "nan" strings)."""
    v = [float(x) for x in cmd["v_level_frd_m_s"]]
    return np.array([*v, float(cmd["yaw_rate_rad_s"])])


def is_zero(cmd: dict[str, Any], tol: float = 1e-9) -> bool:
    return bool(np.all(np.abs(vec(cmd)) <= tol))
