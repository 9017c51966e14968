"""Every skill module, imported so that each registers its skill and step model in
:data:`mission_skills.skill.SKILLS` before the schema builds its step unions from it.

A new skill is one module: its step model and its skill class, registered together
(``@SKILLS.register(name, step=..., kinds=...)``), and its line here.
"""

from __future__ import annotations

from typing import Annotated, Any, Union

from pydantic import Field

from mission_skills import align, basic, grasp, imagine_servo, pose_diffusion
from mission_skills.schema_base import _Step
from mission_skills.skill import SKILLS

MODULES = (basic, imagine_servo, align, pose_diffusion, grasp)
"""The order skills are listed in (errors: "known skills: ..."), whatever the order in
which their modules happened to be imported."""


def step_models(kind: str) -> dict[str, type[_Step]]:
    """Skill name -> step model for a mission kind, in :data:`MODULES` order."""
    names = [m.__name__ for m in MODULES]
    found = list(SKILLS.steps(kind).items())

    def rank(item: tuple[str, type[_Step]]) -> tuple[int, int]:
        module = item[1].__module__
        return (names.index(module) if module in names else len(names), found.index(item))

    return dict(sorted(found, key=rank))


def step_union(kind: str) -> Any:
    """The step type of a mission kind: the union of its skills' step models,
    discriminated on ``skill:`` (built from the registry, so a new skill is in it)."""
    models = tuple(step_models(kind).values())
    if not models:
        raise ValueError(f"no skill serves {kind!r} missions")
    if len(models) == 1:
        return models[0]
    return Annotated[Union[models], Field(discriminator="skill")]  # noqa: UP007
