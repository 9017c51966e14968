"""pydantic's validation errors -> one ``file:line: field.path: message`` per problem, in
the mission's words (the allowed fields of an unknown one, the skills of each kind, the
bound a number broke)."""

from __future__ import annotations

import types
import typing
from typing import Annotated, Any

import yaml
from pydantic import BaseModel, ValidationError

from mission_skills.schema_base import (
    Loc,
    _key_node_at,
    _line,
    _LocatedIssues,
    _MissionBase,
    _node_at,
    format_loc,
)
from mission_skills.skill import MISSION_KIND_NAMES, SKILLS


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


def _model_at(loc: Loc, root_cls: type[_MissionBase]) -> type[BaseModel] | None:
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
    for kind in SKILLS.kinds_of(tag) if isinstance(tag, str) else ():
        if kind != root_cls.kind:
            here = MISSION_KIND_NAMES[root_cls.kind]
            return f"{tag!r} is a skill of {MISSION_KIND_NAMES[kind]}; {here} takes: {known}"
    return f"unknown skill {tag!r}; known skills: {known}"


def _message(err: Any, root_cls: type[_MissionBase]) -> str:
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
    e: ValidationError, root: yaml.Node, source: str, root_cls: type[_MissionBase]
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
