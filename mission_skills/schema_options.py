"""Typed options for a registered backend, derived from its factory's signature: a
mission's ``controller_options`` are checked at load (names, types, bounds the types
carry), each problem at its ``file:line``, instead of when the controller is built in
the air.

The factory is the one source: its parameters (less those the runtime passes itself,
``dof`` and ``seed``) are the options; their annotations their types; a ``**kwargs``
factory takes other names too (it hands them on). YAML has no tuples, so a tuple
parameter also takes a list of the same length.
"""

from __future__ import annotations

import functools
import inspect
import typing
from collections.abc import Callable, Mapping
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model

from mission_skills.schema_base import Loc, _MissionBase
from mission_skills.schema_errors import _message

RUNTIME_ARGUMENTS = frozenset({"dof", "seed"})
"""Factory parameters the skill fills in itself, never a mission's options."""


def _hints(factory: Callable[..., Any]) -> dict[str, Any]:
    target = factory.__init__ if inspect.isclass(factory) else factory  # type: ignore[misc]
    try:
        return typing.get_type_hints(target)
    except Exception:  # a name only imported for type checking: take the options untyped
        return {}


@functools.cache
def options_model(name: str, factory: Callable[..., Any]) -> type[BaseModel]:
    """The options model of backend ``name`` built by ``factory`` (cached per factory)."""
    hints = _hints(factory)
    fields: dict[str, Any] = {}
    extra: Literal["allow", "forbid"] = "forbid"
    for p in inspect.signature(factory).parameters.values():
        if p.kind is p.VAR_KEYWORD:
            extra = "allow"
            continue
        if p.kind is p.VAR_POSITIONAL or p.name in RUNTIME_ARGUMENTS:
            continue
        default = ... if p.default is p.empty else p.default
        annotation = hints.get(p.name, Any)
        # A tuple from YAML is a list: lax for that field only (list -> tuple).
        lax = "tuple" in str(annotation)
        fields[p.name] = (annotation, Field(default, strict=False) if lax else default)
    config = ConfigDict(extra=extra, strict=True, allow_inf_nan=False, arbitrary_types_allowed=True)
    return create_model(f"{name}-options", __config__=config, **fields)  # type: ignore[call-overload, no-any-return]


def option_issues(
    what: str, name: str, factory: Callable[..., Any], options: Mapping[str, Any], at: Loc
) -> list[tuple[Loc, str]]:
    """Problems of ``options`` for backend ``name`` (a ``what``: "controller"), each at
    ``at`` + its option's path; [] when they would build."""
    model = options_model(name, factory)
    try:
        model.model_validate(dict(options))
    except ValidationError as e:
        issues: list[tuple[Loc, str]] = []
        for err in e.errors():
            loc: Loc = (*at, *err["loc"])
            if err["type"] == "extra_forbidden":
                allowed = ", ".join(model.model_fields)
                msg = f"not an option of {what} {name!r} (its options: {allowed})"
            elif err["type"] == "missing":
                msg = f"{what} {name!r} needs this option"
            else:
                msg = _message(err, _MissionBase)
            issues.append((loc, msg))
        return issues
    return []
