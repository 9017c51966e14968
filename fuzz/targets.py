"""The fuzz targets by name: which module holds the property, where its corpus lies."""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import cast

REPO = Path(__file__).resolve().parent.parent
CORPUS_ROOT = REPO / "tests" / "fuzz" / "corpus"
"""Seed corpora (``<target>/seed-*``) and the crashing inputs found (``<target>/crash-*``)."""

# Modules the fuzzer's coverage instrumentation is applied to: the code under test. Not
# PyYAML (see the mission target) and not pymavlink: instrumenting its generated dialects
# (ardupilotmega.py is 1.5 MB) takes minutes, and the structured chunks of fuzz.mavframe
# reach the handlers without coverage of the parser. The rest runs at full speed.
INSTRUMENTED = ("mission_skills", "i2s_flight", "sitl", "manipulation")


class PropertyViolation(AssertionError):
    """An input broke a target's property: a crash for the fuzzer, a failure for pytest."""


@dataclass(frozen=True)
class Target:
    name: str
    module: str
    summary: str
    uninstrumented: tuple[str, ...] = ()
    """Modules left out of the coverage instrumentation (see the mission target)."""

    @property
    def corpus(self) -> Path:
        return CORPUS_ROOT / self.name

    def check(self) -> Callable[[bytes], None]:
        """Import the target's module (lazily: a target pulls in only what it fuzzes)."""
        return cast(Callable[[bytes], None], importlib.import_module(self.module).check)


TARGETS: dict[str, Target] = {
    t.name: t
    for t in (
        Target(
            "mission",
            "fuzz.mission",
            "mission YAML text -> parse_mission: a valid mission or MissionError naming a line",
            # atheris 2.3's bytecode patching on Python 3.11 miscompiles this module and
            # PyYAML: a segfault in schema._unwrap's loop, an AttributeError in yaml's parser,
            # for inputs that run clean uninstrumented (fuzzer bugs, not ours). Left out,
            # the target runs as a mutation fuzzer with little coverage to guide it; the
            # hypothesis tests (tests/fuzz/test_fuzz_mission.py) know the structure.
            uninstrumented=("mission_skills.schema",),
        ),
        Target(
            "mavlink_shim",
            "fuzz.mavlink_shim",
            "UDP datagrams -> the SITL shim's MAVLink endpoint: no handler error, no bad setpoint",
        ),
        Target(
            "mavlink_app",
            "fuzz.mavlink_app",
            "MAVLink bytes -> the app's pymavlink backend: its telemetry stays finite and valid",
        ),
        Target(
            "link_codec",
            "fuzz.link_codec",
            "Zenoh payloads -> frame/pose/twist/JSON, arm state, agent twist: object or PayloadError",
        ),
        Target(
            "foresight",
            "fuzz.foresight",
            "foresight request/reply payloads -> an object or PayloadError",
        ),
    )
}
