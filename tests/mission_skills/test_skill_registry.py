"""One table of skills: each skill registers its step model with itself, and the
mission schema's step unions and skill lists come from that registry."""

from __future__ import annotations

from typing import Literal

import pytest

from mission_skills import schema, schema_arm
from mission_skills.schema_base import _Step
from mission_skills.skill import SKILLS, SkillRegistry


class _Wave(_Step):
    skill: Literal["wave"]


class _WaveSkill:
    name = "wave"

    def __init__(self, step: _Wave) -> None:
        self.step = step


def test_the_schemas_skills_are_the_registrys() -> None:
    assert SKILLS.steps("drone") == schema.SKILLS
    assert SKILLS.steps("arm") == schema_arm.ARM_SKILLS
    for name, model in schema.SKILLS.items():
        assert SKILLS.create(name, step=model.model_construct(skill=name)).name == name
    assert SKILLS.kinds_of("imagine_servo") == ("drone", "arm")
    assert SKILLS.kinds_of("grasp") == ("arm",)


def test_a_registered_skill_is_in_its_kinds_union_and_nowhere_else() -> None:
    reg = SkillRegistry()
    reg.register("wave", step=_Wave, kinds=("arm",))(_WaveSkill)
    assert reg.steps("arm") == {"wave": _Wave}
    assert reg.steps("drone") == {}
    assert reg.create("wave", step=_Wave(skill="wave")).step.skill == "wave"


def test_registering_without_a_matching_step_model_is_refused() -> None:
    reg = SkillRegistry()
    with pytest.raises(TypeError, match="give its step model"):
        reg.register("wave")
    with pytest.raises(ValueError, match=r"must declare skill: Literal\['dance'\]"):
        reg.register("dance", step=_Wave, kinds=("drone",))
    with pytest.raises(ValueError, match="kinds must name some of drone, arm"):
        reg.register("wave", step=_Wave, kinds=("boat",))
    reg.register("wave", step=_Wave, kinds=("drone",))(_WaveSkill)
    with pytest.raises(ValueError, match="registered twice"):
        reg.register("wave", step=_Wave, kinds=("drone",))(_WaveSkill)
