"""The sections of a drone mission besides its steps: signing, the simulator, the vehicle,
the foresight, the safety overrides, the camera and its mount."""

from __future__ import annotations

import re
import typing
from typing import Annotated, Any, Literal, TypeAlias

from pydantic import Field, field_validator, model_validator

import i2s_flight.foresight  # noqa: F401  (registers the foresights a mission may name)
from i2s_flight.autopilot.signing import looks_like_key
from i2s_flight.autopilot.url import ConnectionUrlError, parse_url
from i2s_flight.foresight.base import FORESIGHTS
from i2s_flight.frames import CameraMount
from i2s_flight.safety import NON_NEGATIVE_FIELDS, SafetyLimits
from i2s_flight.types import Intrinsics
from mission_skills.schema_base import (
    Loc,
    Name,
    PosFloat,
    PosInt,
    _LocatedIssues,
    _Model,
    overrides_of,
)
from mission_skills.schema_options import option_issues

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
    """The subgoal generator: a registry name and the options its factory takes (checked
    here against the factory's signature; ``timeout_s`` is the skill's deadline per
    subgoal, for every backend)."""

    backend: Name
    options: dict[str, Any] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _backend_and_options(self) -> ForesightConfig:
        if self.backend not in FORESIGHTS:
            known = ", ".join(FORESIGHTS.names())
            raise _LocatedIssues([(("backend",), f"unknown {self.backend!r}; known: {known}")])
        options = {k: v for k, v in self.options.items() if k != "timeout_s"}
        factory = FORESIGHTS.factory(self.backend)
        assert factory is not None  # in FORESIGHTS: checked above
        issues = option_issues("foresight", self.backend, factory, options, ("options",))
        if issues:
            raise _LocatedIssues(issues)
        return self


class SafetyOverrides(overrides_of(SafetyLimits, non_negative=NON_NEGATIVE_FIELDS)):  # type: ignore[misc]
    """Any :class:`i2s_flight.safety.SafetyLimits` field; the rest keep their defaults.
    The fields are SafetyLimits' own (built from its dataclass fields, not copied)."""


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
