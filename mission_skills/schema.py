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

Backend names (autopilot, camera, foresight, controller) are checked by the runtime's
registries, which this module does not import.
"""

from __future__ import annotations

import dataclasses
import math
import re
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, ClassVar, Literal, TypeAlias

import yaml
from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    ValidationError,
    field_validator,
    model_validator,
)

from i2s_flight.autopilot.signing import looks_like_key
from i2s_flight.autopilot.url import ConnectionUrlError, parse_url
from i2s_flight.frames import CameraMount
from i2s_flight.safety import SafetyLimits, SafetyLimitsError
from i2s_flight.types import Intrinsics

if TYPE_CHECKING:
    from mission_skills.schema_arm import ArmMission

MISSIONS_DIR = Path(__file__).with_name("missions")
"""Where the shipped missions live (``door_cross.yaml``, ...)."""

Loc = tuple[str | int, ...]

PosFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
PosInt = Annotated[int, Field(gt=0)]
Name = Annotated[str, Field(min_length=1, pattern=r"^\S+$")]


class MissionError(ValueError):
    """A mission file that can't be flown. ``issues`` holds one ``file:line: ...`` per problem."""

    def __init__(self, issues: Sequence[str]) -> None:
        self.issues = tuple(issues)
        super().__init__("\n".join(self.issues))


class _LocatedIssues(ValueError):
    """Raised inside validators to report problems at their own locations."""

    def __init__(self, issues: Sequence[tuple[Loc, str]]) -> None:
        self.issues = tuple(issues)
        super().__init__("; ".join(f"{format_loc(loc)}: {msg}" for loc, msg in self.issues))


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)


# ---------------------------------------------------------------------------- sections


_ENV_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
_SECRET_WORDS = ("key", "secret", "passw", "token")
_KEY_IN_CLEAR = (
    "a MAVLink signing key must never be written in a mission (whoever reads the file could "
    "command the vehicle): put it in a file only you can read (i2s-flight keys mavlink --out "
    "PATH) and give signing: {key_file: PATH}, or give signing: {key_env: NAME}"
)


def _keys_in_clear(data: Any, loc: Loc, allowed: frozenset[str]) -> list[tuple[Loc, str]]:
    """Fields that hold a key in clear: a secret-sounding name or a key-looking value."""
    issues: list[tuple[Loc, str]] = []
    if isinstance(data, list):
        data = dict(enumerate(data))
    if not isinstance(data, dict):
        return issues
    for name, value in data.items():
        at = (*loc, name)
        secretive = isinstance(name, str) and any(w in name.lower() for w in _SECRET_WORDS)
        if secretive and name not in allowed:
            issues.append((at, _KEY_IN_CLEAR))
        elif isinstance(value, str) and looks_like_key(value):
            issues.append((at, f"this value looks like a signing key itself; {_KEY_IN_CLEAR}"))
        elif isinstance(value, dict | list):
            issues += _keys_in_clear(value, at, allowed)
    return issues


class SigningConfig(_Model):
    """MAVLink 2 signing: where the key is (one of the two), never the key itself."""

    key_file: str | None = None
    """A file holding the key (mode 0600 or 0400; hex, base64 or 32 raw bytes); a relative
    path is relative to the mission file's folder."""
    key_env: str | None = None
    """An environment variable holding the key in hex, e.g. ``I2S_MAVLINK_KEY``."""
    link_id: Annotated[int, Field(ge=0, le=255)] = 0
    """Our link id in the signature (tells our streams apart if several links share a key)."""

    @model_validator(mode="after")
    def _one_source(self) -> SigningConfig:
        if (self.key_file is None) == (self.key_env is None):
            raise ValueError("give key_file: PATH or key_env: NAME, exactly one of them")
        if self.key_env is not None and not _ENV_NAME_RE.match(self.key_env):
            raise _LocatedIssues(
                [(("key_env",), f"expected an environment variable name, got {self.key_env!r}")]
            )
        return self


SimWorld: TypeAlias = Literal["plain", "door", "door-easy"]
SIM_WORLDS: tuple[str, ...] = typing.get_args(SimWorld)
"""The embedded SITL's scenes (sitl/world.py, sitl/door_world.py) a mission may name."""
GOAL_WORLDS: frozenset[str] = frozenset({"door", "door-easy"})
"""The scenes with a goal: there the SITL's judge decides success (the door crossed)."""


class SimSection(_Model):
    """The embedded SITL (``vehicle.connection: sitl``): which scene it starts. The command
    line's ``--world`` overrides it; a flight on a real vehicle ignores it."""

    world: SimWorld = "door"
    """``plain`` (a ground plane, no goal: the steps decide), ``door`` (the paper's door,
    a start drawn from the seed) or ``door-easy`` (the door straight ahead); in a door
    world the mission succeeds only if the judge saw the door crossed."""


class VehicleConfig(_Model):
    """How to reach the autopilot. Leave out to take it from the command line."""

    connection: str | None = None
    """``sitl`` (start the embedded simulator) or a MAVSDK-style URL: ``udpin://0.0.0.0:14540``, ``udpout://host:port``,
    ``tcpout://host:port``, ``serial:///dev/ttyACM0:921600``."""
    autopilot: Name = "mavlink"
    """Autopilot backend by registry name (``mavlink`` = pymavlink, ``mavsdk``)."""
    connect_timeout_s: PosFloat = 30.0
    """The wait for the autopilot's first HEARTBEAT."""
    ready_timeout_s: PosFloat = 90.0
    """Then the wait for a position, home and healthy sensors: a cold ArduCopter sends its
    first LOCAL_POSITION_NED about 41 s after boot."""
    signing: SigningConfig | None = None
    """MAVLink 2 signing (``autopilot: mavlink`` only): ``{key_file: PATH}`` or
    ``{key_env: NAME}``; the embedded SITL gets the same key."""

    @model_validator(mode="before")
    @classmethod
    def _no_key_in_clear(cls, data: Any) -> Any:
        issues = _keys_in_clear(data, (), frozenset({"key_file", "key_env"}))
        if issues:
            raise _LocatedIssues(issues)
        return data

    @field_validator("connection")
    @classmethod
    def _connection_url(cls, v: str | None) -> str | None:
        if v is None or v == "sitl":
            return v
        try:  # the parser the autopilot backends use: the same forms, the same messages
            parse_url(v)
        except ConnectionUrlError as e:
            raise ValueError(
                f"expected 'sitl' or scheme://address; got {v!r}: {e.reason}"
            ) from None
        return v


class ForesightConfig(_Model):
    """The subgoal generator: a registry name and the options its factory takes."""

    backend: Name
    options: dict[str, Any] = Field(default_factory=dict)


class SafetyOverrides(_Model):
    """Any :class:`i2s_flight.safety.SafetyLimits` field; the rest keep their defaults."""

    max_speed_xy_m_s: PosFloat | None = None
    max_speed_up_m_s: PosFloat | None = None
    max_speed_down_m_s: PosFloat | None = None
    max_yaw_rate_rad_s: PosFloat | None = None
    max_accel_m_s2: PosFloat | None = None
    max_yaw_accel_rad_s2: PosFloat | None = None
    geofence_radius_m: PosFloat | None = None
    min_alt_m: NonNegFloat | None = None
    max_alt_m: PosFloat | None = None
    fence_margin_m: NonNegFloat | None = None

    def limits(self, base: SafetyLimits | None = None) -> SafetyLimits:
        """``base`` (default: the governor's defaults) with these overrides applied."""
        return dataclasses.replace(base or SafetyLimits(), **self.model_dump(exclude_none=True))

    @model_validator(mode="after")
    def _consistent(self) -> SafetyOverrides:
        try:
            self.limits()
        except SafetyLimitsError as e:
            raise _LocatedIssues([((e.field,), f"{e.expected}, got {e.value!r}")]) from None
        return self


class IntrinsicsConfig(_Model):
    fx: PosFloat
    fy: PosFloat
    cx: float
    cy: float


class MountConfig(_Model):
    """Camera on the body: pitched up from level (deg), offset in body FRD (m)."""

    pitch_up_deg: Annotated[float, Field(ge=-90, le=90)] = 0.0
    offset_frd_m: Annotated[list[float], Field(min_length=3, max_length=3)] = Field(
        default_factory=lambda: [0.1, 0.0, 0.0]
    )

    def mount(self) -> CameraMount:
        x, y, z = self.offset_frd_m
        return CameraMount(pitch_up_deg=self.pitch_up_deg, offset_frd_m=(x, y, z))


class CameraConfig(_Model):
    """The onboard camera: backend by registry name, image size, rate, optics, mount."""

    backend: Name = "zenoh_stream"
    options: dict[str, Any] = Field(default_factory=dict)
    width: PosInt = 256
    height: PosInt = 256
    fps: PosFloat = 30.0
    vfov_deg: Annotated[float, Field(gt=0, lt=180)] | None = None
    """Vertical field of view; or give ``intrinsics``; or neither (the stream carries K)."""
    intrinsics: IntrinsicsConfig | None = None
    mount: MountConfig = Field(default_factory=MountConfig)

    @model_validator(mode="after")
    def _one_optics(self) -> CameraConfig:
        if self.vfov_deg is not None and self.intrinsics is not None:
            raise _LocatedIssues([(("vfov_deg",), "give vfov_deg or intrinsics, not both")])
        return self

    def camera_intrinsics(self) -> Intrinsics | None:
        """K from ``intrinsics`` or ``vfov_deg``; None when the camera supplies its own."""
        if self.intrinsics is not None:
            k = self.intrinsics
            return Intrinsics(k.fx, k.fy, k.cx, k.cy, self.width, self.height)
        if self.vfov_deg is not None:
            return Intrinsics.from_fov(self.width, self.height, self.vfov_deg)
        return None


# ---------------------------------------------------------------------------- skills


class _Step(_Model):
    """Base of the skill steps; ``skill`` is the discriminator."""


class Takeoff(_Step):
    """Arm, climb to ``alt_m`` above home (None: the autopilot's takeoff altitude)."""

    skill: Literal["takeoff"]
    alt_m: PosFloat | None = None
    timeout_s: PosFloat = 30.0


class Hold(_Step):
    """Hover in place for ``duration_s``."""

    skill: Literal["hold"]
    duration_s: PosFloat


class Goto(_Step):
    """Fly a relative offset: ``north_m/east_m/down_m`` (NED) or ``forward_m/right_m/down_m``
    (body, yaw-aligned at the start of the step)."""

    skill: Literal["goto"]
    north_m: float | None = None
    east_m: float | None = None
    forward_m: float | None = None
    right_m: float | None = None
    down_m: float | None = None
    speed_m_s: PosFloat = 0.5
    acceptance_m: PosFloat = 0.15
    timeout_s: PosFloat | None = None
    """None: twice the straight-line time plus 10 s."""

    @model_validator(mode="after")
    def _one_frame(self) -> Goto:
        ned = [k for k in ("north_m", "east_m") if getattr(self, k) is not None]
        body = [k for k in ("forward_m", "right_m") if getattr(self, k) is not None]
        if ned and body:
            raise _LocatedIssues(
                [
                    (
                        (body[0],),
                        "use north_m/east_m/down_m (NED) or forward_m/right_m/down_m (body), "
                        f"not both; got {', '.join(ned + body)}",
                    )
                ]
            )
        if not ned and not body and self.down_m is None:
            raise ValueError(
                "needs an offset: north_m/east_m/down_m (NED) or forward_m/right_m/down_m (body)"
            )
        return self

    @property
    def frame(self) -> Literal["ned", "body_frd"]:
        return "body_frd" if self.forward_m is not None or self.right_m is not None else "ned"

    @property
    def offset_m(self) -> tuple[float, float, float]:
        """The offset in :attr:`frame`: (north, east, down) or (forward, right, down)."""
        if self.frame == "body_frd":
            return (self.forward_m or 0.0, self.right_m or 0.0, self.down_m or 0.0)
        return (self.north_m or 0.0, self.east_m or 0.0, self.down_m or 0.0)

    @property
    def effective_timeout_s(self) -> float:
        if self.timeout_s is not None:
            return self.timeout_s
        return 2.0 * math.dist((0.0, 0.0, 0.0), self.offset_m) / self.speed_m_s + 10.0


class Yaw(_Step):
    """Turn by ``angle_deg`` (positive: clockwise seen from above, as NED yaw) at ``rate_deg_s``."""

    skill: Literal["yaw"]
    angle_deg: Annotated[float, Field(ge=-360, le=360)]
    rate_deg_s: PosFloat = 30.0
    timeout_s: PosFloat | None = None
    """None: twice the turn time plus 5 s."""

    @property
    def effective_timeout_s(self) -> float:
        if self.timeout_s is not None:
            return self.timeout_s
        return 2.0 * abs(self.angle_deg) / self.rate_deg_s + 5.0


class ImagineServo(_Step):
    """The paper's Algorithm 1: imagine a subgoal, servo to it, repeat until the foresight
    "has arrived" (two successive subgoals closer than ``eps_p``) or the budget is spent."""

    skill: Literal["imagine_servo"]
    prompt: Annotated[str, Field(min_length=1)]
    eps_p: PosFloat = 200.0
    """Successive-subgoal difference: MSE over pixels and channels of uint8 RGB."""
    eps_phi: PosFloat = 650.0
    """Photometric error ``sum (I - I*)^2 / (H * W)`` under which a subgoal is reached."""
    subgoal_budget: PosInt = 12
    timeout_s: PosFloat = 180.0
    controller: Name = "rtvs"
    controller_options: dict[str, Any] = Field(default_factory=dict)
    servo_max_steps: PosInt = 300
    """Control steps per subgoal before moving on to the next one."""

    @field_validator("prompt")
    @classmethod
    def _prompt_not_blank(cls, v: str) -> str:
        if not v.strip():
            raise ValueError(f"must not be blank, got {v!r}")
        return v.strip()


class PoseDiffusion(_Step):
    """The paper's Pose-Diffusion baseline: a policy trained on the demonstrations
    (``i2s-flight train-policy``) samples the next camera motion from each frame; flown as
    ``motion / step_time_s`` (speed and turn rate capped) until its translation stays below
    ``stop_translation_m`` for a few frames (arrived) or ``max_steps`` frames have run."""

    skill: Literal["pose_diffusion"]
    model_dir: Annotated[str, Field(min_length=1)]
    """The policy folder (``OUT/model`` of ``i2s-flight train-policy``: config.json, model.safetensors)."""
    max_steps: PosInt = 900
    sample_steps: PosInt = 10
    """DDIM denoising steps per action."""
    stop_translation_m: PosFloat = 0.1
    step_time_s: PosFloat = 1.0
    """The time one predicted motion (one demonstration step) is flown in."""
    max_speed_m_s: PosFloat = 0.5
    max_rate_rad_s: PosFloat = 0.8
    timeout_s: PosFloat = 120.0

    @field_validator("model_dir")
    @classmethod
    def _model_folder(cls, v: str) -> str:
        # Checked before take-off: a missing model would otherwise fail in the air.
        try:
            folder = Path(v).expanduser()
        except RuntimeError:  # ~nosuchuser/...: no home to expand to
            raise ValueError(f"cannot expand the home folder in {v!r}") from None
        if not (folder / "config.json").is_file():
            raise ValueError(f"no pose-diffusion model folder (with config.json) at {v!r}")
        return v


class Forward(_Step):
    """The hard-coded crossing: fly ``distance_m`` straight ahead at ``speed_m_s``."""

    skill: Literal["forward"]
    distance_m: PosFloat
    speed_m_s: PosFloat
    timeout_s: PosFloat | None = None
    """None: twice the nominal time plus 10 s."""

    @property
    def effective_timeout_s(self) -> float:
        if self.timeout_s is not None:
            return self.timeout_s
        return 2.0 * self.distance_m / self.speed_m_s + 10.0


class Land(_Step):
    """Land where the vehicle is and wait until it reports landed."""

    skill: Literal["land"]
    timeout_s: PosFloat = 60.0


class Rtl(_Step):
    """Return to home and land there."""

    skill: Literal["rtl"]
    timeout_s: PosFloat = 120.0


Step = Annotated[
    Takeoff | Hold | Goto | Yaw | ImagineServo | PoseDiffusion | Forward | Land | Rtl,
    Field(discriminator="skill"),
]
SKILLS: dict[str, type[_Step]] = {
    "takeoff": Takeoff,
    "hold": Hold,
    "goto": Goto,
    "yaw": Yaw,
    "imagine_servo": ImagineServo,
    "pose_diffusion": PoseDiffusion,
    "forward": Forward,
    "land": Land,
    "rtl": Rtl,
}
"""Skill name (the ``skill:`` value) -> its step model."""


# ---------------------------------------------------------------------------- mission


class _MissionBase(_Model):
    """What every kind of mission has: a name, a description, its place in the file."""

    kind: ClassVar[str] = ""
    skills: ClassVar[dict[str, type[_Step]]] = {}

    name: Annotated[str, Field(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$")]
    description: str = ""

    _source: str = PrivateAttr(default="<mission>")
    _root: yaml.Node | None = PrivateAttr(default=None)

    def where(self, loc: Loc) -> str:
        """``file:line`` of a location such as ``("steps", 2)``, for runtime messages."""
        line = _line_of(self._root, loc)
        return f"{self._source}:{line}" if line is not None else self._source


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
            if isinstance(step, Goto | Forward) and step.speed_m_s > lim.max_speed_xy_m_s:
                yield (
                    (*at, "speed_m_s"),
                    f"exceeds safety.max_speed_xy_m_s ({lim.max_speed_xy_m_s:g}), "
                    f"got {step.speed_m_s!r}",
                )
            if isinstance(step, Yaw):
                max_deg_s = math.degrees(lim.max_yaw_rate_rad_s)
                if step.rate_deg_s > max_deg_s + 1e-9:
                    yield (
                        (*at, "rate_deg_s"),
                        f"exceeds safety.max_yaw_rate_rad_s ({lim.max_yaw_rate_rad_s:g} rad/s = "
                        f"{max_deg_s:.1f} deg/s), got {step.rate_deg_s!r}",
                    )
            if isinstance(step, ImagineServo) and self.foresight is None:
                yield at, "needs a 'foresight:' section (backend: ..., options: ...) in the mission"
        if airborne:
            last = len(self.steps) - 1
            yield ("steps", last), "the mission ends in the air: add a land or rtl step"


AnyMission: TypeAlias = "Mission | ArmMission"
MISSION_KINDS: dict[str, type[_MissionBase]] = {"vehicle": Mission}
"""The robot section that makes a mission of its kind (neither: a drone mission); the
arm kind (``robot:``) registers itself from :mod:`mission_skills.schema_arm`."""
SKILL_KINDS: dict[str, tuple[str, dict[str, type[_Step]]]] = {
    "drone": ("a drone mission (vehicle:)", SKILLS),
}
"""Mission kind -> (how to name it in errors, its skill table)."""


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


def _line(node: yaml.Node) -> int:
    return node.start_mark.line + 1


def _compose(text: str, source: str) -> tuple[yaml.Node | None, Any]:
    """YAML -> (node tree with line marks, plain data); syntax errors with file:line."""
    depth, line = _flow_depth(text)
    if depth > MAX_FLOW_DEPTH:  # PyYAML's scanner is quadratic in it: 2000 deep takes 10 s
        raise MissionError(
            [f"{source}:{line}: YAML error: [ and {{ nested more than {MAX_FLOW_DEPTH} deep"]
        )
    try:  # the loader checks the characters as it is made: a control character raises here
        loader = yaml.SafeLoader(text)
    except yaml.reader.ReaderError as e:
        line = text.count("\n", 0, max(e.position, 0)) + 1
        raise MissionError(
            [f"{source}:{line}: YAML error: {e.reason} (character #x{e.character:04x})"]
        ) from None
    try:
        root = loader.get_single_node()
        if root is None:
            return None, None
        dupes = list(_duplicate_keys(root, [MAX_YAML_NODES]))
        if dupes:
            raise MissionError(
                [
                    f"{source}:{_line(k)}: duplicate key {k.value!r} (first at line {first})"
                    for k, first in dupes
                ]
            )
        return root, loader.construct_document(root)
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        line = mark.line + 1 if mark is not None else 1
        what = e.problem or e.context or "invalid YAML"
        if e.context and e.problem:
            ctx_line = f" at line {e.context_mark.line + 1}" if e.context_mark else ""
            what = f"{e.problem} ({e.context}{ctx_line})"
        raise MissionError([f"{source}:{line}: YAML syntax error: {what}"]) from None
    except yaml.YAMLError as e:
        raise MissionError([f"{source}:1: YAML error: {e}"]) from None
    except _TooManyNodes as e:
        raise MissionError(
            [
                f"{source}:{_line(e.node)}: the YAML expands to more than {MAX_YAML_NODES} "
                "values (an alias that refers to itself, or aliases of aliases)"
            ]
        ) from None
    except RecursionError:
        raise MissionError(
            [f"{source}:1: YAML error: nested too deeply (or an alias that refers to itself)"]
        ) from None
    except MissionError:
        raise
    except (ValueError, OverflowError) as e:  # a constructor: int over 4300 digits, 2020-13-45
        raise MissionError([f"{source}:1: YAML error: {e}"]) from None
    finally:
        loader.dispose()


MAX_FLOW_DEPTH = 100
"""Flow collections (``[``, ``{``) a mission may nest; a real one nests two or three."""


def _flow_depth(text: str) -> tuple[int, int]:
    """The deepest nesting of ``[``/``{`` and its line; brackets in strings count too
    (an over-estimate: only a string of 100 unmatched brackets would be refused)."""
    depth = deepest = 0
    line = at_line = 1
    for ch in text:
        if ch in "[{":
            depth += 1
            if depth > deepest:
                deepest, at_line = depth, line
        elif ch in "]}":
            depth = max(depth - 1, 0)
        elif ch == "\n":
            line += 1
    return deepest, at_line


MAX_YAML_NODES = 100_000
"""Values a mission may expand to, an alias counted each time it is used (a mission has a
few hundred): walking an alias bomb ("billion laughs": nine lines of aliases of aliases)
would otherwise take hours, and a self-referring alias for ever."""


class _TooManyNodes(Exception):
    def __init__(self, node: yaml.Node) -> None:
        self.node = node


def _duplicate_keys(
    node: yaml.Node, budget: list[int]
) -> typing.Iterator[tuple[yaml.ScalarNode, int]]:
    budget[0] -= 1
    if budget[0] < 0:
        raise _TooManyNodes(node)
    if isinstance(node, yaml.MappingNode):
        seen: dict[str, int] = {}
        for k, v in node.value:
            if isinstance(k, yaml.ScalarNode) and k.value != "<<":
                if k.value in seen:
                    yield k, seen[k.value]
                else:
                    seen[k.value] = _line(k)
            yield from _duplicate_keys(v, budget)
    elif isinstance(node, yaml.SequenceNode):
        for item in node.value:
            yield from _duplicate_keys(item, budget)


def _node_at(root: yaml.Node | None, loc: Loc) -> yaml.Node | None:
    """The deepest node along ``loc``; elements not in the YAML (union tags) are skipped."""
    node = root
    for el in loc:
        if isinstance(node, yaml.MappingNode) and isinstance(el, str):
            for k, v in node.value:
                if isinstance(k, yaml.ScalarNode) and k.value == el:
                    node = v
                    break
        elif isinstance(node, yaml.SequenceNode) and isinstance(el, int):
            if 0 <= el < len(node.value):
                node = node.value[el]
            else:
                break
    return node


def _key_node_at(root: yaml.Node | None, loc: Loc) -> yaml.Node | None:
    """For an unknown field: the key node itself (its value may be on another line)."""
    parent = _node_at(root, loc[:-1])
    if isinstance(parent, yaml.MappingNode):
        for k, _ in parent.value:
            if isinstance(k, yaml.ScalarNode) and k.value == loc[-1]:
                return k
    return parent


def _line_of(root: yaml.Node | None, loc: Loc) -> int | None:
    node = _node_at(root, loc)
    return _line(node) if node is not None else None


def format_loc(loc: Loc) -> str:
    """``("steps", 3, "forward", "speed_m_s")`` -> ``steps[3].forward.speed_m_s``."""
    out = ""
    for el in loc:
        if isinstance(el, int):
            out += f"[{el}]"
        else:
            out += f".{el}" if out else str(el)
    return out or "(mission)"


def _unwrap(annotation: Any) -> Any:
    """``X | None`` / ``Annotated[X, ...]`` / ``list[X]`` -> X (for field lookups)."""
    while True:
        origin = typing.get_origin(annotation)
        args = typing.get_args(annotation)
        if origin is Annotated:
            annotation = args[0]
        elif origin in (typing.Union, types.UnionType):
            rest = [a for a in args if a is not type(None)]
            if len(rest) != 1:
                return annotation
            annotation = rest[0]
        elif origin is list:
            annotation = args[0]
        else:
            return annotation


def _model_at(loc: Loc, root_cls: type[_MissionBase] = Mission) -> type[BaseModel] | None:
    """The model class whose field ``loc[-1]`` is, walking from the mission class."""
    cls: Any = root_cls
    for el in loc[:-1]:
        if isinstance(el, int):
            continue
        if isinstance(el, str) and el in root_cls.skills:
            cls = root_cls.skills[el]
            continue
        if isinstance(cls, type) and issubclass(cls, BaseModel) and el in cls.model_fields:
            cls = _unwrap(cls.model_fields[el].annotation)
        else:
            return None
    return cls if isinstance(cls, type) and issubclass(cls, BaseModel) else None


_TYPE_NAMES = {
    "float_type": "a number",
    "float_parsing": "a number",
    "int_type": "an integer",
    "int_parsing": "an integer",
    "int_from_float": "an integer",
    "string_type": "a string",
    "bool_type": "true or false",
    "dict_type": "a mapping",
    "list_type": "a list",
    "model_type": "a mapping",
    "model_attributes_type": "a mapping",
}


def _num(x: Any) -> str:
    return f"{x:g}" if isinstance(x, float) else str(x)


def _unknown_skill(tag: Any, root_cls: type[_MissionBase]) -> str:
    known = ", ".join(root_cls.skills)
    for kind, (what, table) in SKILL_KINDS.items():
        if kind != root_cls.kind and tag in table:
            here = SKILL_KINDS[root_cls.kind][0]
            return f"{tag!r} is a skill of {what}; {here} takes: {known}"
    return f"unknown skill {tag!r}; known skills: {known}"


def _message(err: Any, root_cls: type[_MissionBase] = Mission) -> str:
    t, ctx, value = err["type"], err.get("ctx") or {}, err.get("input")
    if t == "missing":
        return "required field is missing"
    if t == "extra_forbidden":
        model = _model_at(tuple(err["loc"]), root_cls)
        allowed = f" (allowed: {', '.join(model.model_fields)})" if model else ""
        return f"unknown field{allowed}"
    if t == "union_tag_invalid":
        return _unknown_skill(ctx.get("tag"), root_cls)
    if t == "union_tag_not_found":
        return f"a step needs a 'skill:' key; known skills: {', '.join(root_cls.skills)}"
    if t in ("greater_than", "greater_than_equal", "less_than", "less_than_equal"):
        op, bound = {
            "greater_than": (">", "gt"),
            "greater_than_equal": (">=", "ge"),
            "less_than": ("<", "lt"),
            "less_than_equal": ("<=", "le"),
        }[t]
        return f"must be {op} {_num(ctx[bound])}, got {value!r}"
    if t == "finite_number":
        return f"must be a finite number, got {value!r}"
    loc = tuple(err["loc"])
    if t in ("model_type", "model_attributes_type") and len(loc) == 2 and loc[0] == "steps":
        return f"a step is a mapping such as '- skill: takeoff', got {value!r}"
    if t in _TYPE_NAMES:
        return f"expected {_TYPE_NAMES[t]}, got {value!r} ({type(value).__name__})"
    if t == "literal_error":
        return f"expected {ctx.get('expected')}, got {value!r}"
    if t == "string_too_short":
        return f"must not be empty, got {value!r}"
    if t in ("too_short", "too_long"):
        return f"{err['msg'].replace('List', 'list')}, got {value!r}"
    if t == "string_pattern_mismatch":
        return f"must match {ctx.get('pattern')}, got {value!r}"
    if t == "value_error":
        return str(err["msg"]).removeprefix("Value error, ")
    return f"{err['msg']}, got {value!r}"


def _format_errors(
    e: ValidationError, root: yaml.Node, source: str, root_cls: type[_MissionBase] = Mission
) -> list[str]:
    issues: list[tuple[int, str]] = []
    for err in e.errors():
        loc: Loc = tuple(err["loc"])
        located = (err.get("ctx") or {}).get("error")
        if err["type"] == "value_error" and isinstance(located, _LocatedIssues):
            for sub_loc, msg in located.issues:
                full = loc + sub_loc
                issues.append(_issue(root, full, msg, source, key=False))
            continue
        key = err["type"] == "extra_forbidden"
        issues.append(_issue(root, loc, _message(err, root_cls), source, key=key))
    issues.sort(key=lambda x: x[0])
    return [msg for _, msg in issues]


def _issue(root: yaml.Node, loc: Loc, msg: str, source: str, key: bool) -> tuple[int, str]:
    node = _key_node_at(root, loc) if key else _node_at(root, loc)
    line = _line(node) if node is not None else 1
    # A union tag names the skill in the path; YAML has it as `skill:`, the path keeps it.
    return line, f"{source}:{line}: {format_loc(loc)}: {msg}"


# The arm kind (robot:) registers its mission class and skills; last, as it builds on the above.
from mission_skills import schema_arm  # noqa: E402, F401
