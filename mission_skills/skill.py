"""The Skill protocol, what a skill may touch (SkillContext), and the registry.

A skill is built from its validated mission step (``SKILLS.create(step.skill, step=step)``)
and run with a context. It commands the vehicle only through the runtime
(``ctx.rt.command``), which governs every setpoint; it ends with a SkillResult or raises
(FlightFault, AutopilotError, CameraError, ForesightError), and the runner then holds and
lands.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np

from i2s_flight.camera.base import Camera
from i2s_flight.flightlog import FlightLog, RunFolder
from i2s_flight.foresight.base import Foresight
from i2s_flight.registry import Registry
from i2s_flight.runtime import FlightRuntime


@dataclass
class SkillResult:
    ok: bool
    detail: str = ""
    data: dict[str, Any] = field(default_factory=dict)


@dataclass
class SkillContext:
    rt: FlightRuntime
    camera: Camera | None
    foresight: Foresight | None
    flightlog: FlightLog | None
    run: RunFolder | None
    T_body_cam: np.ndarray
    seed: int = 0
    foresight_timeout_s: float = 30.0  # one subgoal; longer -> the skill aborts (hold, land)
    # progress(skill=..., subgoal=..., pe=..., ...) -> None: the live display
    progress: Callable[..., None] = field(default=lambda **_: None)

    @property
    def autopilot(self) -> Any:
        return self.rt.autopilot


@runtime_checkable
class Skill(Protocol):
    name: str

    async def run(self, ctx: SkillContext) -> SkillResult: ...


SKILLS: Registry[Skill] = Registry("skill")
