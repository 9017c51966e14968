"""What every mission module shares: the error types, the strict base model, the step base,
the common field types, and the YAML node lookups that turn a field path into ``file:line``.

The mission kinds (:mod:`mission_skills.schema`, :mod:`mission_skills.schema_arm`), their
sections (:mod:`mission_skills.schema_sections`) and the skills' step models (each in its
skill's module) all build on this module, which imports none of them.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Annotated, Any, ClassVar

import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    PrivateAttr,
    create_model,
    model_validator,
)

from i2s_flight.safety import SafetyLimitsError

Loc = tuple[str | int, ...]

PosFloat = Annotated[float, Field(gt=0)]
NonNegFloat = Annotated[float, Field(ge=0)]
PosInt = Annotated[int, Field(gt=0)]
Name = Annotated[str, Field(min_length=1, pattern=r"^\S+$")]


def _not_blank(v: str) -> str:
    if not v.strip():
        raise ValueError(f"must not be blank, got {v!r}")
    return v.strip()


#: A foresight prompt: text, stripped; blank is refused.
Prompt = Annotated[str, Field(min_length=1), AfterValidator(_not_blank)]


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


class _Step(_Model):
    """Base of the skill steps; ``skill`` (a ``Literal`` of the skill's name in each step
    model) is the discriminator of a mission's step union."""

    skill: str


# ---------------------------------------------------------------------------- YAML nodes


def _line(node: yaml.Node) -> int:
    return node.start_mark.line + 1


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


# ---------------------------------------------------------------------------- limits


class _LimitOverrides(_Model):
    """Base of :func:`overrides_of`'s models: the fields given, applied to the limits."""

    limits_cls: ClassVar[type[Any]]

    def limits(self, base: Any = None) -> Any:
        """``base`` (default: the governor's defaults) with these overrides applied."""
        return dataclasses.replace(base or self.limits_cls(), **self.model_dump(exclude_none=True))

    @model_validator(mode="after")
    def _consistent(self) -> _LimitOverrides:
        # The limits' own checks (min < max, margin < radius), reported at their field.
        try:
            self.limits()
        except SafetyLimitsError as e:
            raise _LocatedIssues([((e.field,), f"{e.expected}, got {e.value!r}")]) from None
        return self


def overrides_of(
    limits_cls: type[Any], *, non_negative: frozenset[str] = frozenset()
) -> type[_LimitOverrides]:
    """A mission section that may override any field of the governor's limits dataclass
    ``limits_cls``, built from its fields so a new limit is a mission field at once (each
    optional, > 0, or >= 0 when named in ``non_negative``; the rest keep their defaults)."""
    fields: dict[str, Any] = {
        f.name: ((NonNegFloat if f.name in non_negative else PosFloat) | None, None)
        for f in dataclasses.fields(limits_cls)
    }
    model = create_model(  # type: ignore[call-overload]
        f"{limits_cls.__name__}Overrides", __base__=_LimitOverrides, **fields
    )
    model.limits_cls = limits_cls
    return model  # type: ignore[no-any-return]
