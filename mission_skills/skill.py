"""The Skill protocol, what a skill may touch (SkillContext, RobotRuntime), and the registry.

A skill registers itself and its step model (the mission fields it takes) in one place,
``@SKILLS.register("name", step=StepModel, kinds=("drone",))``; the mission schema builds
its step unions from the registry. A skill is built from its validated mission step
(``SKILLS.create(step.skill, step=step)``) and run with a context. It commands the robot only through the runtime, which governs
every command: ``ctx.rt.command_twist(twist, source)`` for a controller's twist (any robot),
``ctx.rt.command(BodyVelocityCommand)`` in the drone's own skills. It ends with a
SkillResult or raises (FlightFault, AutopilotError, CameraError, ForesightError), and the
runner then makes the robot safe (``rt.safe_end()``: the drone holds and lands, the arm
stops).

:class:`RobotRuntime` is the surface that robot-agnostic skills (``imagine_servo``) and the
runner use; :class:`~i2s_flight.app.runtime.FlightRuntime` (a multirotor over MAVLink) and
:class:`~i2s_flight.app.arm_runtime.ArmRuntime` (an arm agent over Zenoh) implement it.
Arm-only skills (``grasp``) use :class:`ArmSurface` on top of it.
"""

from __future__ import annotations

from collections.abc import Callable, Coroutine
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, TypeVar, get_args, runtime_checkable

import numpy as np

from i2s_flight.camera.base import Camera
from i2s_flight.foresight.base import Foresight
from i2s_flight.registry import Registry
from i2s_flight.servo.dof import DofSpec
from i2s_flight.types import Frame, Twist

if TYPE_CHECKING:
    from mission_skills.schema_base import _Step

T = TypeVar("T")


@runtime_checkable
class RobotRuntime(Protocol):
    """What a skill may do to any robot; every command passes the robot's one governor.

    Time: :meth:`now` is the robot's clock (sim time in simulation). Frames: the eye camera
    (the drone's front camera, the arm's wrist camera) with latest-frame semantics; inside
    ``with rt.consume_frames():`` the skill acknowledges each frame with :meth:`frame_done`
    (lockstep simulators wait for it).
    """

    def now(self) -> float: ...

    async def sleep(self, duration_s: float, poll_s: float = 0.02) -> None: ...

    # --- commands -------------------------------------------------------------------------
    @property
    def engaged(self) -> bool:
        """Commands reach the robot (the drone is in offboard, the arm's stream runs)."""
        ...

    async def engage(self) -> None:
        """Start commanding (drone: enter offboard; arm: start the twist stream)."""
        ...

    def command_twist(self, twist: Twist, source: str) -> None:
        """The newest desired twist from a controller, in the frame of :meth:`servo_dof`
        ("body_frd" for the drone, "camera" for the arm); raises ValueError if it is not."""
        ...

    def hold(self, source: str = "hold") -> None:
        """Stay where you are (zero velocity), through the governor."""
        ...

    # --- what a controller needs ----------------------------------------------------------
    def servo_dof(self) -> DofSpec:
        """The DoF a controller solves in: ``multirotor4`` (drone), ``camera6`` (arm)."""
        ...

    def servo_attitude(self) -> np.ndarray | None:
        """``R_level_body`` for a 4-DoF solve (the drone's roll/pitch); None for the arm."""
        ...

    def camera_pose(self) -> np.ndarray | None:
        """``T_ned_cam`` (4x4) from the robot's own state estimate (the autopilot's attitude
        and local position, and the mount), for the servo's depth from motion and its tilt
        corrections; None when unknown (the arm)."""
        ...

    def servo_velocity(self) -> np.ndarray | None:
        """The robot's current velocity in the DoF of :meth:`servo_dof`, for a controller
        that models the carrier's velocity lag; None when unknown (the arm)."""
        ...

    def aux_frames(self) -> tuple[Frame, ...]:
        """Fresh frames of the robot's other cameras (the arm's overhead view), for
        multi-view foresight models; () when there are none."""
        ...

    # --- frames ---------------------------------------------------------------------------
    @property
    def frame_clocked(self) -> bool:
        """Time moves only on frames (a deterministic lockstep simulator): whatever a skill
        does between two waits, imagining included, takes no sim time."""
        ...

    async def next_frame(self, after_index: int = -1, timeout_s: float | None = None) -> Frame: ...

    @property
    def latest_frame(self) -> Frame | None: ...

    def frame_done(self, frame: Frame) -> None: ...

    def consume_frames(self) -> AbstractContextManager[Any]: ...

    # --- faults, aborts, the end ----------------------------------------------------------
    def check(self) -> None:
        """Raise the pending abort, if any (skills call this in their loops)."""
        ...

    def fault(self, kind: str, detail: str) -> Exception:
        """Record a fault and return it (as a FlightFault) for the caller to raise."""
        ...

    def clear_abort(self) -> None: ...

    async def abortable(self, coro: Coroutine[Any, Any, T]) -> T: ...

    async def safe_end(self) -> str:
        """After a failed step: make the robot safe and say what was done."""
        ...

    async def outcome(self) -> dict[str, Any] | None:
        """The simulator judge's verdict now (after the robot has settled), or None where
        there is no judge (a real robot; the drone SITL's judge is read from its record)."""
        ...


@runtime_checkable
class ArmSurface(RobotRuntime, Protocol):
    """The extra a manipulator runtime offers arm-only skills (``grasp``)."""

    def pose_base_cam(self) -> np.ndarray | None:
        """``T_base_cam`` (4x4) of the wrist camera from the latest state, or None."""
        ...

    async def set_gripper(self, closed: bool, timeout_s: float = 3.0) -> bool:
        """Command the gripper; True once the state reports it, False on timeout."""
        ...


@dataclass
class SkillResult:
    ok: bool
    detail: str = ""
    data: dict[str, Any] = field(default_factory=dict)


class SkillLog(Protocol):
    """Where skills record what they did: the app's flight log
    (:class:`i2s_flight.app.flightlog.FlightLog`) is one. A protocol, so skills need not
    import the app that runs them."""

    def write(self, kind: str, /, *, t_s: float | None = None, **fields: Any) -> dict[str, Any]:
        """One record of ``kind`` with ``fields``."""
        ...

    def servo(
        self,
        *,
        step: int,
        subgoal: int,
        photometric_error: float,
        twist: Twist,
        t_s: float | None = None,
        **extra: Any,
    ) -> dict[str, Any]:
        """One control step: ``step`` counts over the whole run, ``subgoal`` from 0."""
        ...

    def skill(
        self, name: str, status: str, *, t_s: float | None = None, **extra: Any
    ) -> dict[str, Any]:
        """A skill step changed state (start, done, failed, aborted)."""
        ...


class SkillImages(Protocol):
    """Where skills save images (subgoals, reached views): the app's run folder
    (:class:`i2s_flight.app.run_folder.RunFolder`) is one."""

    def save_image(self, subfolder: str, name: str, image: np.ndarray, *, rgb: bool = True) -> Path:
        """Write ``images/<subfolder>/<name>.png``; returns its path relative to the run.
        Encodes and writes on the caller's thread: from a skill, call it in a thread
        (``await asyncio.to_thread(ctx.run.save_image, ...)``)."""
        ...


@dataclass
class SkillContext:
    rt: Any  # a RobotRuntime (typed Any so the drone's own skills reach FlightRuntime's API)
    camera: Camera | None
    foresight: Foresight | None
    flightlog: SkillLog | None
    run: SkillImages | None
    # The drone's camera mount. The runtime owns it (``FlightRuntime(T_body_cam=...)``);
    # given here too, it must agree with the runtime's (checked).
    T_body_cam: np.ndarray | None = None
    seed: int = 0
    foresight_timeout_s: float = 30.0  # one subgoal; longer -> the skill aborts (hold, land)
    # progress(skill=..., subgoal=..., pe=..., ...) -> None: the live display
    progress: Callable[..., None] = field(default=lambda **_: None)

    def __post_init__(self) -> None:
        mount = getattr(self.rt, "T_body_cam", None)
        given = self.T_body_cam
        if (
            given is not None
            and mount is not None
            and not np.allclose(np.asarray(given), np.asarray(mount), atol=1e-9)
        ):
            raise ValueError(
                "SkillContext.T_body_cam differs from the runtime's camera mount; pass "
                "the mount to the runtime (FlightRuntime(T_body_cam=...))"
            )

    @property
    def robot(self) -> RobotRuntime:
        """The runtime, typed as the robot-agnostic surface."""
        rt: RobotRuntime = self.rt
        return rt

    @property
    def autopilot(self) -> Any:
        """The drone's autopilot (drone skills only)."""
        return self.rt.autopilot


@runtime_checkable
class Skill(Protocol):
    name: str

    async def run(self, ctx: SkillContext) -> SkillResult: ...


MISSION_KIND_NAMES: dict[str, str] = {
    "drone": "a drone mission (vehicle:)",
    "arm": "an arm mission (robot:)",
}
"""The kinds of mission a skill may serve, and how errors name them."""


class SkillRegistry(Registry[Skill]):
    """Skill name -> (factory, step model, mission kinds): the one table of skills.

    The schema reads :meth:`steps` to build each mission kind's step union, the runner
    :meth:`create` to build a step's skill; a new skill is one ``register`` call in its
    own module (listed in :mod:`mission_skills.catalog`)."""

    def __init__(self) -> None:
        super().__init__("skill")
        self._steps: dict[str, type[_Step]] = {}
        self._kinds: dict[str, tuple[str, ...]] = {}

    def register(  # type: ignore[override]
        self, name: str, step: type[_Step] | None = None, kinds: tuple[str, ...] = ()
    ) -> Callable[[Callable[..., Skill]], Callable[..., Skill]]:
        if step is None:
            raise TypeError(f"skill {name!r}: give its step model (register(name, step=...))")
        tags = (
            get_args(step.model_fields["skill"].annotation) if "skill" in step.model_fields else ()
        )
        if tags != (name,):
            raise ValueError(
                f"skill {name!r}: its step model {step.__name__} must declare "
                f"skill: Literal[{name!r}], got {tags or 'none'}"
            )
        unknown = [k for k in kinds if k not in MISSION_KIND_NAMES]
        if not kinds or unknown:
            raise ValueError(
                f"skill {name!r}: kinds must name some of {', '.join(MISSION_KIND_NAMES)}, "
                f"got {kinds!r}"
            )
        deco = super().register(name)
        self._steps[name] = step
        self._kinds[name] = kinds
        return deco

    def steps(self, kind: str) -> dict[str, type[_Step]]:
        """The step models of a mission kind, by skill name, in registration order."""
        return {n: m for n, m in self._steps.items() if kind in self._kinds[n]}

    def kinds_of(self, name: str) -> tuple[str, ...]:
        """The mission kinds that take skill ``name`` (() if there is no such skill)."""
        return self._kinds.get(name, ())


SKILLS = SkillRegistry()
"""Every skill: its factory (built from its validated step), its step model, its kinds."""


def skill_uses_camera(name: str) -> bool:
    """Whether the skill ``name`` reads the camera (its class sets ``uses_camera = True``).

    A mission of take-off, goto and land must fly on a vehicle whose camera stream is not
    running: the app opens a camera only for missions with such a skill (issue 16 #10)."""
    return bool(getattr(SKILLS.factory(name), "uses_camera", False))
