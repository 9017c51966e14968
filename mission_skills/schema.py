"""Mission YAML -> a validated :class:`Mission`; every error names file, line, field and value.

A mission is checked completely before anything is sent to a vehicle::

    mission = load_mission("mission_skills/missions/door_cross.yaml")
    for i, step in enumerate(mission.steps):
        print(mission.where(("steps", i)), step.skill)

Errors are :class:`MissionError` with one line per problem, e.g.::

    door_cross.yaml:12: steps[3].forward.speed_m_s: must be > 0, got -1.0

Three layers of checks, all reported with ``file:line``:

1. YAML syntax and duplicate keys (PyYAML marks).
2. Structure and types (pydantic v2, strict: no ``"0.5"`` for a number, no unknown fields,
   no NaN/inf; steps are a union discriminated on ``skill:``).
3. Meaning (:meth:`Mission._check_meaning`): speeds within the safety limits, the takeoff
   altitude inside the altitude band, motion only between a takeoff and a land/rtl, the
   mission ends on the ground, ``imagine_servo`` has a ``foresight:`` section.

Two kinds of mission, told apart by their robot section: ``vehicle:`` (or neither) is a
drone mission (:class:`Mission`), ``robot:`` an arm mission (:class:`ArmMission`: reach
with ``imagine_servo``, then ``grasp``). Each kind has its own skills, safety limits and
camera section; a skill of the other kind is refused naming the kind it belongs to.

The foresight and a step's controller are checked here, name and options (typed from the
backend's own signature, :mod:`~mission_skills.schema_options`); the autopilot and camera
names by the runtime's registries when they are built.

Where the pieces are: the shared base (errors, field types, YAML node lookups) in
:mod:`~mission_skills.schema_base`; the YAML reading in :mod:`~mission_skills.schema_yaml`;
pydantic errors to ``file:line`` messages in :mod:`~mission_skills.schema_errors`; the
sections (vehicle, camera, safety, ...) in :mod:`~mission_skills.schema_sections`; each
skill's step model in its skill's module, registered with the skill
(:data:`mission_skills.skill.SKILLS`), the step unions built from that registry
(:mod:`~mission_skills.catalog`). This module holds the drone mission and the loader and
re-exports the names callers use.
"""

from __future__ import annotations

import math
import typing
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, ClassVar, TypeAlias

from pydantic import Field, ValidationError, model_validator

from i2s_flight.safety import SafetyLimits
from mission_skills.align import Align
from mission_skills.basic import Forward, Goto, Hold, Land, Rtl, Takeoff, Yaw
from mission_skills.catalog import step_models, step_union
from mission_skills.imagine_servo import ImagineServo
from mission_skills.pose_diffusion import PoseDiffusion
from mission_skills.schema_arm import ArmMission
from mission_skills.schema_base import (
    Loc,
    MissionError,
    Name,
    NonNegFloat,
    PosFloat,
    PosInt,
    _key_node_at,
    _line,
    _LocatedIssues,
    _MissionBase,
    _Step,
    format_loc,
)
from mission_skills.schema_errors import _format_errors
from mission_skills.schema_sections import (
    GOAL_WORLDS,
    SIM_WORLDS,
    CameraConfig,
    ForesightConfig,
    IntrinsicsConfig,
    MountConfig,
    SafetyOverrides,
    SigningConfig,
    SimSection,
    SimWorld,
    VehicleConfig,
)
from mission_skills.schema_yaml import MAX_FLOW_DEPTH, MAX_YAML_NODES, _compose

__all__ = [
    "GOAL_WORLDS",
    "MAX_FLOW_DEPTH",
    "MAX_YAML_NODES",
    "MISSIONS_DIR",
    "MISSION_KINDS",
    "SIM_WORLDS",
    "SKILLS",
    "Align",
    "AnyMission",
    "ArmMission",
    "CameraConfig",
    "ForesightConfig",
    "Forward",
    "Goto",
    "Hold",
    "ImagineServo",
    "IntrinsicsConfig",
    "Land",
    "Loc",
    "Mission",
    "MissionError",
    "MountConfig",
    "Name",
    "NonNegFloat",
    "PosFloat",
    "PosInt",
    "PoseDiffusion",
    "Rtl",
    "SafetyOverrides",
    "SigningConfig",
    "SimSection",
    "SimWorld",
    "Step",
    "Takeoff",
    "VehicleConfig",
    "Yaw",
    "format_loc",
    "load_mission",
    "parse_mission",
    "shipped_mission",
]

MISSIONS_DIR = Path(__file__).with_name("missions")
"""Where the shipped missions live (``door_cross.yaml``, ...)."""

if TYPE_CHECKING:
    Step: TypeAlias = _Step
else:
    Step = step_union("drone")
SKILLS: dict[str, type[_Step]] = step_models("drone")
"""Skill name (the ``skill:`` value) -> its step model, for drone missions (from the skill
registry)."""


# ---------------------------------------------------------------------------- mission


class Mission(_MissionBase):
    """A validated drone mission. Build with :func:`load_mission` (file:line errors) or
    :func:`parse_mission`; ``Mission.model_validate(dict)`` runs the same checks."""

    kind: ClassVar[str] = "drone"
    skills: ClassVar[dict[str, type[_Step]]] = SKILLS

    vehicle: VehicleConfig = Field(default_factory=VehicleConfig)
    foresight: ForesightConfig | None = None
    safety: SafetyOverrides = Field(default_factory=SafetyOverrides)
    camera: CameraConfig = Field(default_factory=CameraConfig)
    sim: SimSection = Field(default_factory=SimSection)
    steps: Annotated[list[Step], Field(min_length=1)]

    @property
    def limits(self) -> SafetyLimits:
        """The governor's limits for this mission (defaults with ``safety:`` applied)."""
        return self.safety.limits()

    @model_validator(mode="after")
    def _check_meaning(self) -> Mission:
        issues = list(self._meaning_issues())
        if issues:
            raise _LocatedIssues(issues)
        return self

    def _meaning_issues(self) -> typing.Iterator[tuple[Loc, str]]:
        lim = self.limits
        airborne = False
        for i, step in enumerate(self.steps):
            at: Loc = ("steps", i, step.skill)
            # 1. Flight phase: motion only in the air; the mission ends on the ground.
            if isinstance(step, Takeoff):
                if airborne:
                    yield at, "takeoff while already in the air (no land/rtl before it)"
                airborne = True
            elif isinstance(step, Land | Rtl):
                if not airborne:
                    yield at, f"{step.skill} while on the ground (no takeoff before it)"
                airborne = False
            elif not airborne:
                yield at, f"{step.skill} needs the vehicle in the air: add a takeoff step first"
            # 2. Values the governor would clip or refuse.
            if isinstance(step, Takeoff) and step.alt_m is not None:
                lo, hi = lim.min_alt_m + lim.fence_margin_m, lim.max_alt_m - lim.fence_margin_m
                if not lo <= step.alt_m <= hi:
                    yield (
                        (*at, "alt_m"),
                        f"must lie in the altitude band the governor allows, [{lo:g}, {hi:g}] m "
                        f"(safety min_alt_m/max_alt_m minus fence_margin_m), got {step.alt_m!r}",
                    )
            if isinstance(step, Goto | Forward | Align) and step.speed_m_s > lim.max_speed_xy_m_s:
                yield (
                    (*at, "speed_m_s"),
                    f"exceeds safety.max_speed_xy_m_s ({lim.max_speed_xy_m_s:g}), "
                    f"got {step.speed_m_s!r}",
                )
            if isinstance(step, Yaw | Align):
                max_deg_s = math.degrees(lim.max_yaw_rate_rad_s)
                if step.rate_deg_s > max_deg_s + 1e-9:
                    yield (
                        (*at, "rate_deg_s"),
                        f"exceeds safety.max_yaw_rate_rad_s ({lim.max_yaw_rate_rad_s:g} rad/s = "
                        f"{max_deg_s:.1f} deg/s), got {step.rate_deg_s!r}",
                    )
            if isinstance(step, ImagineServo | Align) and self.foresight is None:
                yield at, "needs a 'foresight:' section (backend: ..., options: ...) in the mission"
        if airborne:
            last = len(self.steps) - 1
            yield ("steps", last), "the mission ends in the air: add a land or rtl step"


AnyMission: TypeAlias = "Mission | ArmMission"
MISSION_KINDS: dict[str, type[_MissionBase]] = {"vehicle": Mission, "robot": ArmMission}
"""The robot section that makes a mission of its kind (neither: a drone mission)."""


# ---------------------------------------------------------------------------- loading


def shipped_mission(name: str) -> Path:
    """Path of a mission shipped with the package, by name (``door_cross``)."""
    path = MISSIONS_DIR / f"{name}.yaml"
    if not path.is_file():
        known = ", ".join(sorted(p.stem for p in MISSIONS_DIR.glob("*.yaml")))
        raise MissionError([f"no shipped mission {name!r}; shipped: {known}"])
    return path


def load_mission(path: str | Path) -> AnyMission:
    """Read and validate a mission file; raises :class:`MissionError` (file:line: ...)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise MissionError([f"{path}: cannot read the mission file: {e}"]) from None
    return parse_mission(text, source=str(path))


def parse_mission(text: str, source: str = "<string>") -> AnyMission:
    """Validate mission YAML text; ``source`` names it in errors. The robot section picks
    the kind (:data:`MISSION_KINDS`)."""
    root, data = _compose(text, source)
    if root is None:
        raise MissionError([f"{source}:1: the mission file is empty"])
    if not isinstance(data, dict):
        kind = type(data).__name__
        raise MissionError(
            [f"{source}:{_line(root)}: a mission is a mapping (name:, steps:, ...), got a {kind}"]
        )
    sections = [k for k in MISSION_KINDS if k in data]
    if len(sections) > 1:
        node = _key_node_at(root, (sections[1],))
        line = _line(node) if node is not None else 1
        raise MissionError(
            [
                f"{source}:{line}: {sections[1]}: give vehicle: (a drone) or robot: (an arm), "
                "not both"
            ]
        )
    cls = MISSION_KINDS[sections[0]] if sections else Mission
    try:
        mission = cls.model_validate(data)
    except ValidationError as e:
        raise MissionError(_format_errors(e, root, source, cls)) from None
    mission._source = source
    mission._root = root
    # A class of MISSION_KINDS: Mission or ArmMission.
    return mission  # type: ignore[return-value]
