"""Property-based fuzzing of the mission parser (drone and arm missions).

Every input either loads to a valid mission or raises MissionError whose lines are
``file:line: ...`` (``fuzz.mission.check_text``); never another exception, never a hang.
Inputs: the shipped missions with one field dropped, replaced (wrong types, huge numbers,
NaN/inf, unicode, deep nesting) or added; YAML-shaped text; raw text; YAML's own traps.
"""

from __future__ import annotations

import math
import time
from typing import Any

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from fuzz.mission import check_text
from mission_skills.schema import MISSIONS_DIR, MissionError, parse_mission
from tests.fuzz._profile import fuzz_settings

SHIPPED = {p.stem: yaml.safe_load(p.read_text()) for p in sorted(MISSIONS_DIR.glob("*.yaml"))}

HOSTILE = st.one_of(
    st.none(),
    st.booleans(),
    st.sampled_from(
        [0, -1, 2**63, -(2**63), 10**400, 1e308, -1e-308, math.nan, math.inf, -math.inf]
    ),
    st.integers(),
    st.floats(),
    st.text(max_size=40),
    st.sampled_from(
        ["", " ", "~nosuchuser/x", "\x00", "💥" * 20, "sitl", "tcp/1.2.3.4:99999", "1e999"]
    ),
)
VALUES = st.recursive(
    HOSTILE,
    lambda inner: st.one_of(
        st.lists(inner, max_size=4), st.dictionaries(st.text(max_size=12), inner, max_size=4)
    ),
    max_leaves=12,
)


def _paths(obj: Any, at: tuple[Any, ...] = ()) -> list[tuple[Any, ...]]:
    out = [at]
    if isinstance(obj, dict):
        for k, v in obj.items():
            out += _paths(v, (*at, k))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out += _paths(v, (*at, i))
    return out


def _mutate(obj: Any, path: tuple[Any, ...], how: str, value: Any, key: str) -> Any:
    if not path:
        return value if how == "replace" else obj
    head, rest = path[0], path[1:]
    copy: Any = dict(obj) if isinstance(obj, dict) else list(obj)
    if rest:
        copy[head] = _mutate(copy[head], rest, how, value, key)
    elif how == "drop":
        del copy[head]
    elif how == "replace":
        copy[head] = value
    elif isinstance(copy[head], dict):  # "add": a key the schema does not know, or does
        copy[head] = {**copy[head], key: value}
    else:
        copy[head] = value
    return copy


@st.composite
def mutated_missions(draw: st.DrawFn) -> str:
    mission = SHIPPED[draw(st.sampled_from(sorted(SHIPPED)))]
    for _ in range(draw(st.integers(1, 3))):
        path = draw(st.sampled_from(_paths(mission)))
        how = draw(st.sampled_from(["drop", "replace", "add"]))
        key = draw(
            st.sampled_from(["skill", "alt_m", "speed_m_s", "robot", "vehicle", "steps", "x"])
        )
        mission = _mutate(mission, path, how, draw(VALUES), key)
    return yaml.safe_dump(mission, allow_unicode=draw(st.booleans()), sort_keys=False)


TOKENS = st.sampled_from(
    [
        "name: m",
        "steps:",
        "  - skill: takeoff",
        "  - skill: land",
        "  - skill: grasp",
        "robot: {connection: sim, task: red_cube}",
        "vehicle: {connection: sitl}",
        "foresight: {backend: oracle}",
        "  - {skill: forward, distance_m: 1, speed_m_s: .nan}",
        "  - {skill: goto}",
        "&a [1, *a]",
        "*a",
        "<<: *a",
        "- ",
        "  ",
        ":",
        "{",
        "[",
        "? x",
        "!!binary 4pyT",
        "!!python/object:os.system",
        "\t",
        "---",
        "...",
        "%YAML 1.1",
        "alt_m: 0x1F",
        "alt_m: 1_000",
        "alt_m: 1:30",
        "2020-13-45",
        "~",
        "'unterminated",
        '"\\x00"',
    ]  # fmt: skip
)


@fuzz_settings(60)
@given(mutated_missions())
def test_mutated_shipped_missions_load_or_raise_mission_error(text: str) -> None:
    check_text(text)


@fuzz_settings(100)
@given(st.lists(TOKENS, max_size=12).map("\n".join))
def test_yaml_shaped_text_loads_or_raises_mission_error(text: str) -> None:
    check_text(text)


@fuzz_settings(100)
@given(st.text(max_size=300))
def test_any_text_loads_or_raises_mission_error(text: str) -> None:
    check_text(text)


@fuzz_settings(50)
@given(VALUES)
def test_any_yaml_document_loads_or_raises_mission_error(doc: Any) -> None:
    check_text(yaml.safe_dump(doc))


def _alias_bomb(levels: int) -> str:
    lines = ["l0: &l0 [x, x, x, x, x, x, x, x, x, x]"]
    lines += [f"l{i}: &l{i} [" + ", ".join([f"*l{i - 1}"] * 10) + "]" for i in range(1, levels)]
    return "\n".join(lines) + "\nname: a\nsteps: [{skill: takeoff}, {skill: land}]\n"


# What the fuzzers found (tests/fuzz/corpus/mission/crash-*) and the probes around them,
# each with the message the fix gives.
FOUND = {
    "control character": (
        "name: a\nsteps:\n - skill: \x1b\n",
        ":3: YAML error: special characters",
    ),
    "int of 5000 digits": (
        "name: a\nsteps:\n- {skill: takeoff, alt_m: " + "9" * 5000 + "}\n",
        "4300 digits",
    ),
    "self-referring alias": ("name: a\nsteps: &s [*s]\n", "nested too deeply (or an alias"),
    "nested 2000 deep": (
        "[" * 2000 + "]" * 2000,
        ":1: YAML error: [ and { nested more than 100 deep",
    ),
    "nested 90 deep": ("name: " + "[" * 90 + "]" * 90, ":1: name: expected a string"),
    "alias bomb": (_alias_bomb(9), "expands to more than 100000 values"),
    "unknown home": (
        "name: a\nsteps:\n- skill: takeoff\n- {skill: pose_diffusion, model_dir: '~nosuchuser9/m'}\n- skill: land\n",
        ":4: steps[1].pose_diffusion.model_dir: cannot expand the home folder",
    ),
    "bad date": (
        "name: 2020-13-45\nsteps: [{skill: takeoff}, {skill: land}]\n",
        ":1: YAML error: month must be",
    ),
}


@pytest.mark.parametrize("name", sorted(FOUND))
def test_found_inputs_raise_a_mission_error_naming_the_problem(name: str) -> None:
    text, expected = FOUND[name]
    t0 = time.monotonic()
    with pytest.raises(MissionError) as e:
        parse_mission(text, source="m.yaml")
    assert expected in str(e.value), str(e.value)
    assert time.monotonic() - t0 < 5.0  # the alias bomb took hours before the node budget


def test_ordinary_aliases_still_load() -> None:
    text = "name: a\nd: &d {skill: hold, duration_s: 1}\nsteps: [{skill: takeoff}, *d, *d, {skill: land}]\n"
    with pytest.raises(MissionError, match="d: unknown field"):  # the anchor's key is a field
        parse_mission(text)
    ok = "name: a\nsteps:\n- {skill: takeoff}\n- &h {skill: hold, duration_s: 1}\n- *h\n- {skill: land}\n"
    assert [s.skill for s in parse_mission(ok).steps] == ["takeoff", "hold", "hold", "land"]
