"""Typed options for a registered backend, derived from its factory's signature: a
mission's ``controller_options`` and ``foresight.options`` are checked at load (names,
types), each problem at its ``file:line``, instead of when the backend is built.

The factory is the one source: its parameters (less those the runtime passes itself:
a controller's ``dof`` and ``seed``) are the options, their annotations their types; a
``**kwargs`` factory takes other names too (it hands them on, e.g. the oracle and remote
foresights to their builders). YAML has no tuples or paths, so a tuple parameter also
takes a list of its length and a path parameter a string.
"""

from __future__ import annotations

import functools
import inspect
import operator
import types
import typing
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, create_model

from mission_skills.schema_base import Loc, _MissionBase
from mission_skills.schema_errors import _message

CONTROLLER_RUNTIME_ARGUMENTS = frozenset({"dof", "seed"})
"""A controller's factory parameters that the skill fills in itself, never options."""


def _hints(factory: Callable[..., Any]) -> dict[str, Any]:
    target = factory.__init__ if inspect.isclass(factory) else factory  # type: ignore[misc]
    try:
        return typing.get_type_hints(target)
    except Exception:  # a name only imported for type checking: take the options untyped
        return {}


def _yaml_form(annotation: Any) -> Any:
    """``annotation`` as YAML can give it: a tuple also as a list of its length, a path
    also as a string (strict otherwise: no "0.5" for a number)."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin in (typing.Union, types.UnionType):
        return functools.reduce(operator.or_, [_yaml_form(a) for a in args])
    if origin is tuple and args and Ellipsis not in args:
        items: Any = functools.reduce(operator.or_, args)
        n = len(args)
        as_list: Any = Annotated[list[items], Field(min_length=n, max_length=n)]  # type: ignore[valid-type]
        return annotation | as_list
    if annotation is Path:
        return str | Path
    return annotation


def _type_text(annotation: Any) -> str:
    """``str | pathlib.Path`` -> ``str | Path``: an annotation as a reader writes it."""
    text = annotation.__name__ if isinstance(annotation, type) else str(annotation)
    for prefix in ("pathlib.", "typing.", "numpy.", "collections.abc."):
        text = text.replace(prefix, "")
    return text


@functools.cache
def options_model(
    name: str, factory: Callable[..., Any], runtime: frozenset[str] = frozenset()
) -> type[BaseModel]:
    """The options model of backend ``name`` built by ``factory``, less the ``runtime``
    arguments (cached)."""
    hints = _hints(factory)
    fields: dict[str, Any] = {}
    extra: Literal["allow", "forbid"] = "forbid"
    for p in inspect.signature(factory).parameters.values():
        if p.kind is p.VAR_KEYWORD:
            extra = "allow"
            continue
        if p.kind is p.VAR_POSITIONAL or p.name in runtime:
            continue
        # A required parameter may come from the app's builder (the simulator's door for
        # the oracle, the rendered goal for final-image): not required here. Defaults are
        # not validated, so a missing one passes; a given one is checked against its type.
        default = None if p.default is p.empty else p.default
        fields[p.name] = (_yaml_form(hints.get(p.name, Any)), default)
    config = ConfigDict(extra=extra, strict=True, allow_inf_nan=False, arbitrary_types_allowed=True)
    return create_model(f"{name}-options", __config__=config, **fields)  # type: ignore[call-overload, no-any-return]


def option_issues(
    what: str,
    name: str,
    factory: Callable[..., Any],
    options: Mapping[str, Any],
    at: Loc,
    runtime: frozenset[str] = frozenset(),
) -> list[tuple[Loc, str]]:
    """Problems of ``options`` for backend ``name`` (a ``what``: "controller"), each at
    ``at`` + its option's path; [] when they would build."""
    model = options_model(name, factory, runtime)
    try:
        model.model_validate(dict(options))
    except ValidationError as e:
        hints = _hints(factory)
        by_option: dict[Any, list[Any]] = {}
        for err in e.errors():
            by_option.setdefault(err["loc"][0] if err["loc"] else None, []).append(err)
        issues: list[tuple[Loc, str]] = []
        for key, errs in by_option.items():
            err = errs[0]
            if err["type"] == "extra_forbidden":
                allowed = ", ".join(model.model_fields)
                msg = f"not an option of {what} {name!r} (its options: {allowed})"
                issues.append(((*at, key), msg))
            elif len(errs) > 1:  # each member of a union refused it: say what it takes
                expected = _type_text(hints.get(key, Any))
                value = options.get(key)
                msg = f"expected {expected}, got {value!r} ({type(value).__name__})"
                issues.append(((*at, key), msg))
            else:
                issues.append(((*at, *err["loc"]), _message(err, _MissionBase)))
        return issues
    return []
