"""Target ``mission``: mission YAML text through :func:`mission_skills.schema.parse_mission`.

Property: the text loads to a valid mission (drone or arm) that survives a round trip
through ``model_dump``, or it raises :class:`~mission_skills.schema.MissionError` whose
every line is ``<source>:<line>: <what>`` with a line inside the file. Any other
exception, or a hang (the fuzzer's per-input timeout), is a bug.
"""

from __future__ import annotations

import re

from fuzz.targets import PropertyViolation
from mission_skills.schema import MissionError, parse_mission
from mission_skills.schema_arm import ArmMission

SOURCE = "<fuzz>"
_ISSUE = re.compile(r"^<fuzz>:(\d+): .", re.DOTALL)


def check_text(text: str) -> None:
    """The property on mission text (what the hypothesis tests call)."""
    try:
        mission = parse_mission(text, source=SOURCE)
    except MissionError as e:
        # YAML counts \r, \x85, \u2028 and \u2029 as line breaks too; splitlines() all of those.
        n_lines = len(text.splitlines()) + 2
        if not e.issues:
            raise PropertyViolation("MissionError without an issue") from e
        for issue in e.issues:
            m = _ISSUE.match(issue)
            if m is None or not 1 <= int(m.group(1)) <= n_lines:
                raise PropertyViolation(
                    f"issue not of the form <file>:<line>: ...: {issue!r}"
                ) from None
        return
    if not mission.steps:
        raise PropertyViolation("a mission without steps was accepted")
    mission.limits  # noqa: B018 - the governor's limits must build for every valid mission
    dumped = mission.model_dump()
    again = type(mission).model_validate(dumped).model_dump()
    if again != dumped:
        raise PropertyViolation(f"round trip changed the mission: {mission!r} -> {again!r}")
    if isinstance(mission, ArmMission) != ("robot" in mission.model_fields_set):
        raise PropertyViolation("the mission kind does not follow its robot section")


def check(data: bytes) -> None:
    # load_mission reads UTF-8 and refuses what does not decode; every byte string is
    # still worth parsing, so undecodable bytes become U+FFFD here.
    check_text(data.decode("utf-8", errors="replace"))
