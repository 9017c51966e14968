"""Arm missions (a ``robot:`` section): reach a pre-grasp pose with ``imagine_servo``, then
``grasp``. Validated like drone missions (errors name file:line, field and value); this
:mod:`mission_skills.schema` loads this kind for a mission with a ``robot:`` section.

What differs from a drone mission:

- ``robot:`` instead of ``vehicle:``: the arm agent to talk to (``connection: sim`` starts
  the simulated agent in its own process; ``tcp/HOST:PORT`` or ``tls/HOST:PORT`` is a
  running agent's Zenoh endpoint), the robot name on Zenoh, the simulated task, the clock,
  and the link's security (``security``: the core's TLS / ACL file; docs/security.md).
- ``safety:`` holds the 6-DoF twist governor's limits (:class:`~i2s_flight.safety.TwistLimits`).
- ``camera:`` the wrist camera's image size, and whether the overhead camera is read too
  (multi-view foresight models condition on it).
- Steps: ``imagine_servo`` (the controller solves in the camera's 6 DoF) and ``grasp``.
  A drone skill (takeoff, land, forward, ...) is refused, naming the kind it belongs to.
"""

from __future__ import annotations

import re
import typing
from typing import TYPE_CHECKING, Annotated, ClassVar, Literal, TypeAlias

from pydantic import Field, field_validator, model_validator

from i2s_flight.safety import TwistLimits
from mission_skills.catalog import step_models, step_union
from mission_skills.grasp import Grasp
from mission_skills.imagine_servo import ImagineServo
from mission_skills.schema_base import (
    Loc,
    PosFloat,
    PosInt,
    _LocatedIssues,
    _MissionBase,
    _Model,
    _Step,
    overrides_of,
)
from mission_skills.schema_sections import ForesightConfig

SIM_CONNECTION = "sim"
ROBOT_KINDS = ("xarm",)
_TCP_RE = re.compile(r"^(tcp|tls)/[A-Za-z0-9_.\-\[\]:]+:\d{1,5}$")
RobotName = Annotated[str, Field(pattern=r"^[A-Za-z0-9_\-]+$")]
TaskName = Annotated[str, Field(pattern=r"^[A-Za-z0-9_\-]+$")]


def agent_connection_problem(connection: str) -> str | None:
    """What is wrong with an arm mission's connection (``robot.connection`` or
    ``--connect``), or None: ``sim`` or a Zenoh endpoint ``tcp/HOST:PORT``, ``tls/HOST:PORT``."""
    expected = (
        "expected 'sim' (start the simulated agent) or the agent's Zenoh endpoint "
        "tcp/HOST:PORT or tls/HOST:PORT (e.g. tcp/127.0.0.1:7447)"
    )
    if connection == SIM_CONNECTION:
        return None
    if not _TCP_RE.match(connection):
        return expected
    port = int(connection.rsplit(":", 1)[1])
    if not 1 <= port <= 65535:
        return f"port {port} outside 1..65535; {expected}"
    return None


class RobotConfig(_Model):
    """The arm agent: which robot, where, which simulated task, which clock."""

    kind: Literal["xarm"] = "xarm"
    """The arm model (the agent's backend); only the xArm so far."""
    connection: str = SIM_CONNECTION
    """``sim``: start the simulated agent here (its own process, loopback Zenoh); or the
    Zenoh endpoint of a running agent, ``tcp/HOST:PORT``. The command line's --connect
    overrides it."""
    task: TaskName | None = None
    """The simulated reach task (red_cube, charger, window, sorter_round, stack_top);
    the agent is reset to it with the run's seed. Needed with ``connection: sim``."""
    name: RobotName = "xarm"
    """The robot's name on Zenoh: keys ``i2s/<name>/...``."""
    clock: Literal["lockstep", "realtime"] = "lockstep"
    """``lockstep``: the simulator waits for the core to handle each wrist frame (sim only);
    ``realtime``: the agent runs on the wall clock (always, on a real arm)."""
    rate_hz: Annotated[float, Field(gt=0, le=1000)] = 30.0
    """The agent's control rate (ticks per second of its clock: one wrist frame, one twist
    applied per tick). The embedded simulated agent runs at it; a running agent has its own."""
    connect_timeout_s: PosFloat = 30.0
    security: str | None = None
    """The core's Zenoh security YAML (TLS / mutual TLS certificates, access control: only
    the agent may publish frames and state), a path from the working directory; needed
    for a ``tls/`` connection. See docs/security.md and ``i2s-flight certs make``."""
    agent_security: str | None = None
    """``connection: sim`` only: the embedded agent's security YAML (``--security``); with
    TLS in it the agent listens on ``tls/127.0.0.1:PORT``."""

    @field_validator("connection")
    @classmethod
    def _connection(cls, v: str) -> str:
        problem = agent_connection_problem(v)
        if problem:
            raise ValueError(f"{problem}, got {v!r}")
        return v

    @field_validator("security", "agent_security")
    @classmethod
    def _security_file(cls, v: str | None) -> str | None:
        if v is not None:
            from i2s_flight.link.security import SecuritySpec

            SecuritySpec.load(v)  # SecurityError (a ValueError) naming the field inside
        return v

    @model_validator(mode="after")
    def _security_fits(self) -> RobotConfig:
        from i2s_flight.link.security import load_security

        core_tls = bool(load_security(self.security).tls)
        if self.connection.startswith("tls/") and not core_tls:
            raise _LocatedIssues(
                [(("security",), f"connection {self.connection} needs a security file with tls")]
            )
        if self.agent_security is not None:
            if self.connection != SIM_CONNECTION:
                raise _LocatedIssues(
                    [(("agent_security",), "only with connection: sim (the embedded agent)")]
                )
            if load_security(self.agent_security).tls and not core_tls:
                raise _LocatedIssues(
                    [(("security",), "the embedded agent listens on TLS (agent_security): "
                      "the core needs a security file with tls too")]
                )  # fmt: skip
        return self

    @model_validator(mode="after")
    def _sim_needs_task(self) -> RobotConfig:
        if self.connection == SIM_CONNECTION and self.task is None:
            raise _LocatedIssues(
                [(("task",), "connection: sim needs a task (e.g. task: red_cube)")]
            )
        return self


class TwistSafetyOverrides(overrides_of(TwistLimits)):  # type: ignore[misc]
    """Any :class:`i2s_flight.safety.TwistLimits` field; the rest keep their defaults
    (the fields are TwistLimits' own, built from its dataclass fields)."""


class ArmCameraConfig(_Model):
    """The wrist camera (the one servoed on) and the overhead camera."""

    width: PosInt = 96
    height: PosInt = 96
    overhead: bool = False
    """Also read the overhead camera: its latest frame goes to the foresight with every
    observation (``Observation.aux_frames``), for multi-view models."""

    @model_validator(mode="after")
    def _square(self) -> ArmCameraConfig:
        if self.width != self.height:
            raise _LocatedIssues(
                [(("height",), f"the agent renders square images: expected {self.width}, "
                  f"got {self.height}")]
            )  # fmt: skip
        return self


if TYPE_CHECKING:
    ArmStep: TypeAlias = _Step
else:
    ArmStep = step_union("arm")
ARM_SKILLS: dict[str, type[_Step]] = step_models("arm")
"""Skill name -> its step model, for arm missions (from the skill registry)."""


class ArmMission(_MissionBase):
    """A validated arm mission (see the module docstring)."""

    kind: ClassVar[str] = "arm"
    skills: ClassVar[dict[str, type[_Step]]] = ARM_SKILLS

    robot: RobotConfig
    foresight: ForesightConfig | None = None
    safety: TwistSafetyOverrides = Field(default_factory=TwistSafetyOverrides)
    camera: ArmCameraConfig = Field(default_factory=ArmCameraConfig)
    steps: Annotated[list[ArmStep], Field(min_length=1)]

    @property
    def limits(self) -> TwistLimits:
        """The twist governor's limits (defaults with ``safety:`` applied)."""
        return self.safety.limits()

    @model_validator(mode="after")
    def _check_meaning(self) -> ArmMission:
        issues = list(self._meaning_issues())
        if issues:
            raise _LocatedIssues(issues)
        return self

    def _meaning_issues(self) -> typing.Iterator[tuple[Loc, str]]:
        lim = self.limits
        for i, step in enumerate(self.steps):
            at: Loc = ("steps", i, step.skill)
            if isinstance(step, ImagineServo) and self.foresight is None:
                yield at, "needs a 'foresight:' section (backend: ..., options: ...) in the mission"
            if isinstance(step, Grasp) and step.speed_m_s > lim.max_speed_m_s:
                yield (
                    (*at, "speed_m_s"),
                    f"exceeds safety.max_speed_m_s ({lim.max_speed_m_s:g}), got {step.speed_m_s!r}",
                )
