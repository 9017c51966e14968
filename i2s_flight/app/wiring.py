"""Build the app's parts from a validated mission: camera, foresight, controller context.

Backends are looked up by name; the few that need more than their mission options (the
privileged oracle needs the simulator's door and Zenoh session) get it from a builder
registered here, so the flight code never asks which backend it holds. Builders are per
mission kind (:data:`FORESIGHT_BUILDERS_BY_KIND`): ``oracle`` is the door oracle in a drone
mission and the reach oracle in an arm mission, ``final-image`` the true final view of
either.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from i2s_flight.autopilot.signing import SigningKey, load_key_env, load_key_file
from i2s_flight.camera.base import CAMERAS, Camera
from i2s_flight.foresight.base import FORESIGHTS, LEVEL_VIEW, Foresight
from i2s_flight.frames import CameraMount
from i2s_flight.link import keys
from i2s_flight.registry import Registry
from i2s_flight.types import Intrinsics
from mission_skills.schema import AnyMission, CameraConfig, Mission
from mission_skills.schema_arm import ArmMission

log = logging.getLogger(__name__)


@dataclass
class FlightEnv:
    """Where the mission flies: the Zenoh session (SITL or drone), vehicle and camera names,
    and whether the vehicle is simulated (privileged backends are refused otherwise)."""

    session: Any
    vehicle: str = "uav0"
    camera: str = "front"
    simulated: bool = True
    lockstep: bool = False


def signing_key_file(mission: Mission, mission_path: Path) -> Path | None:
    """``vehicle.signing.key_file`` (``~`` expanded; relative: to the mission's folder)."""
    signing = mission.vehicle.signing
    if signing is None or signing.key_file is None:
        return None
    path = Path(signing.key_file).expanduser()
    return path if path.is_absolute() else (mission_path.parent / path).resolve()


def signing_key(mission: Mission, mission_path: Path) -> SigningKey | None:
    """The mission's MAVLink signing key, read now (a bad file mode or a missing variable
    fails before anything connects); None: no signing."""
    signing = mission.vehicle.signing
    if signing is None:
        return None
    key_file = signing_key_file(mission, mission_path)
    if key_file is not None:
        return load_key_file(key_file, signing.link_id)
    assert signing.key_env is not None
    return load_key_env(signing.key_env, signing.link_id)


def intrinsics_of(cam: CameraConfig) -> Intrinsics:
    if cam.intrinsics is not None:
        k = cam.intrinsics
        return Intrinsics(k.fx, k.fy, k.cx, k.cy, cam.width, cam.height)
    return Intrinsics.from_fov(cam.width, cam.height, cam.vfov_deg or 60.0)


def mount_of(cam: CameraConfig) -> CameraMount:
    x, y, z = (float(v) for v in cam.mount.offset_frd_m)
    return CameraMount(pitch_up_deg=cam.mount.pitch_up_deg, offset_frd_m=(x, y, z))


def build_camera(mission: Mission, env: FlightEnv) -> Camera:
    cam = mission.camera
    opts: dict[str, Any] = dict(cam.options)
    if cam.backend in ("zenoh", "zenoh_stream"):
        opts.setdefault("vehicle", env.vehicle)
        opts.setdefault("camera", env.camera)
        opts.setdefault("session", env.session)
        opts.setdefault("intrinsics", intrinsics_of(cam))
        opts.setdefault("lockstep", env.lockstep)
    return CAMERAS.create(cam.backend, **opts)


ForesightBuilder = Callable[[dict[str, Any], FlightEnv], Foresight]
FORESIGHT_BUILDERS: Registry[Foresight] = Registry("foresight builder")


def world_info(env: FlightEnv, timeout_s: float = 5.0) -> dict[str, Any]:
    """The simulator's world (door geometry), through its privileged queryable.
    Blocks up to ``timeout_s``: call it in a thread, never on the event loop."""
    for reply in env.session.get(keys.world_info(env.vehicle), timeout=timeout_s):
        if reply.ok is not None:
            return dict(json.loads(reply.ok.payload.to_bytes()))
    raise RuntimeError(f"no simulator answered {keys.world_info(env.vehicle)} within {timeout_s} s")


@FORESIGHT_BUILDERS.register("oracle")
def _oracle(options: dict[str, Any], env: FlightEnv) -> Foresight:
    if not env.simulated:
        raise ValueError(
            "foresight 'oracle' is privileged (simulator only); use ip2p or remote on a vehicle"
        )
    door = options.pop("door", None) or world_info(env).get("door")
    if door is None:
        raise ValueError("foresight 'oracle': the simulated world has no door")
    return FORESIGHTS.create(
        "oracle", door=door, vehicle=env.vehicle, camera=env.camera, session=env.session, **options
    )


class _SimFinalImage:
    """``final-image`` without an image file, in the simulator: the true final view (the
    oracle path's last waypoint), rendered once: the paper's RTVS baseline."""

    name = "final-image"
    privileged = True

    def __init__(self, oracle: Any) -> None:
        self._oracle = oracle
        self._image: np.ndarray | None = None

    def reset(self) -> None:
        self._image = None

    async def imagine(self, observation: Any, prompt: str) -> Any:
        from i2s_flight.foresight.base import Subgoal
        from i2s_flight.foresight.oracle import _T_from_pose

        if self._image is None:
            pose = observation.frame.pose_true
            if pose is None:
                raise ValueError("final-image in the simulator needs frame.pose_true")
            path = self._oracle.plan(_T_from_pose(pose))
            view = await self._oracle.view_at(path.waypoints[-1])
            self._image = view.rgb
        return Subgoal(
            self._image, observation.frame.stamp_s, self.name, {"final": True, LEVEL_VIEW: True}
        )

    async def close(self) -> None:
        await self._oracle.close()


@FORESIGHT_BUILDERS.register("final-image")
def _final_image(options: dict[str, Any], env: FlightEnv) -> Foresight:
    if "image" in options:
        return FORESIGHTS.create("final-image", **options)
    if not env.simulated:
        raise ValueError(
            "foresight 'final-image': give options.image (a goal image file) on a vehicle"
        )
    return _SimFinalImage(_oracle({}, env))  # type: ignore[return-value]


@FORESIGHT_BUILDERS.register("remote")
def _remote(options: dict[str, Any], env: Any) -> Foresight:
    """A foresight service over Zenoh (``i2s-flight foresight serve``). ``endpoint`` (or
    ``connect``/``listen`` lists, with ``mode`` and ``tls``) gives the backend its own session;
    without them it shares the mission's. ``request_timeout_s``: its deadline per subgoal
    (``timeout_s`` is the skill's, read by the skill); the rest go to ``RemoteForesight``."""
    from i2s_flight.foresight.remote import zenoh_settings

    opts = dict(options)
    if "request_timeout_s" in opts:
        opts["timeout_s"] = opts.pop("request_timeout_s")
    link = {k: opts.pop(k) for k in ("endpoint", "connect", "listen", "mode", "tls") if k in opts}
    if link:
        opts["settings"] = zenoh_settings(**link)
    else:
        opts["session"] = env.session
    return FORESIGHTS.create("remote", **opts)


# --- arms -------------------------------------------------------------------------------


@dataclass
class ArmEnv:
    """Where an arm mission runs: the Zenoh session of its agent, the robot's name, and
    whether the agent is a simulator (it answers the world query) and runs in lockstep."""

    session: Any
    robot: str = "xarm"
    simulated: bool = True
    lockstep: bool = False


ARM_FORESIGHT_BUILDERS: Registry[Foresight] = Registry("arm foresight builder")


@ARM_FORESIGHT_BUILDERS.register("oracle")
def _reach_oracle(options: dict[str, Any], env: ArmEnv) -> Foresight:
    if not env.simulated:
        raise ValueError(
            "foresight 'oracle' is privileged (simulator only); use ip2p or remote on a real arm"
        )
    from i2s_flight.foresight.oracle_reach import ReachOracle

    return ReachOracle(session=env.session, robot=env.robot, **options)


@ARM_FORESIGHT_BUILDERS.register("final-image")
def _reach_final_image(options: dict[str, Any], env: ArmEnv) -> Foresight:
    if "image" in options:
        return FORESIGHTS.create("final-image", **options)
    if not env.simulated:
        raise ValueError(
            "foresight 'final-image': give options.image (a goal image file) on a real arm"
        )
    from i2s_flight.foresight.oracle_reach import ReachFinalImage

    return ReachFinalImage(session=env.session, robot=env.robot, **options)


ARM_FORESIGHT_BUILDERS.register("remote")(_remote)

FORESIGHT_BUILDERS_BY_KIND: dict[str, Registry[Foresight]] = {
    "drone": FORESIGHT_BUILDERS,
    "arm": ARM_FORESIGHT_BUILDERS,
}
"""Mission kind -> the builders of the foresights that need more than their options."""


def build_arm_cameras(mission: ArmMission, env: ArmEnv) -> tuple[Camera, Camera | None]:
    """The wrist camera (servoed on) and, if the mission reads it, the overhead camera:
    the agent's streams ``i2s/<robot>/camera/{wrist,overhead}``. Lockstep acks are the
    arm runtime's (JSON), not the camera's."""

    def cam(name: str) -> Camera:
        return CAMERAS.create("zenoh", vehicle=env.robot, camera=name, session=env.session)

    return cam("wrist"), (cam("overhead") if mission.camera.overhead else None)


def build_foresight(mission: AnyMission, env: Any, override: str | None = None) -> Foresight | None:
    """The mission's foresight (or ``override``), through the builders of its kind.

    Blocks: a builder may query the simulator (:func:`world_info`, up to 5 s). From the
    event loop call it in a thread: ``await asyncio.to_thread(build_foresight, ...)``."""
    if mission.foresight is None and override is None:
        return None
    name = override or (mission.foresight.backend if mission.foresight else "")
    options = dict(mission.foresight.options) if mission.foresight and not override else {}
    options.pop("timeout_s", None)
    builders = FORESIGHT_BUILDERS_BY_KIND[mission.kind]
    if name in builders:
        return builders.create(name, options=options, env=env)
    return FORESIGHTS.create(name, **options)
