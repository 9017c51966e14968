"""Mission YAML text -> a node tree with line marks and the plain data, refusing what a
mission must not be: a syntax error, a duplicate key, a control character, brackets nested
past :data:`MAX_FLOW_DEPTH`, an alias bomb past :data:`MAX_YAML_NODES`. Every refusal is a
:class:`~mission_skills.schema_base.MissionError` naming ``file:line``."""

from __future__ import annotations

import typing
from typing import Any

import yaml

from mission_skills.schema_base import MissionError, _line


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
