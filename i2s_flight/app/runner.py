"""Chains a mission's steps. On a failed or aborted step: make the robot safe.

1. Build each step's skill from the registry (validated steps only reach here).
2. Run it through the runtime so an abort (SIGINT, a watchdog) cancels it; after it, note
   what the simulator's judge says (``rt.outcome()``; None without a judge).
3. On failure: ``rt.safe_end()``. The drone holds (zero velocity through the governor) for
   a moment, leaves offboard, lands and waits for the ground; the arm stops. With the link
   lost nothing more is sent.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any

from i2s_flight.app.flightlog import to_jsonable
from i2s_flight.app.runtime import FlightFault
from i2s_flight.autopilot.base import AutopilotError
from i2s_flight.camera.base import CameraError
from i2s_flight.foresight.base import ForesightError
from mission_skills import basic, grasp, imagine_servo, pose_diffusion  # noqa: F401  (register the skills)
from mission_skills.schema import AnyMission
from mission_skills.skill import SKILLS, SkillContext, SkillResult

log = logging.getLogger(__name__)

#: Errors a skill may end in; anything else is a bug and propagates (after the safe end).
SKILL_ERRORS = (FlightFault, AutopilotError, CameraError, ForesightError, TimeoutError, ValueError)


@dataclass
class StepReport:
    index: int
    skill: str
    ok: bool
    detail: str
    t_start_s: float
    t_end_s: float
    data: dict[str, Any] = field(default_factory=dict)
    judge: dict[str, Any] | None = None  # the simulator judge's verdict after the step


@dataclass
class MissionReport:
    ok: bool
    steps: list[StepReport]
    failure: str = ""
    safe_end: str = ""  # what the runner did after a failure: "landed", "link lost", ...

    def to_json(self) -> dict[str, Any]:
        return {
            "ok": self.ok,
            "failure": self.failure,
            "safe_end": self.safe_end,
            "steps": [s.__dict__ for s in self.steps],
        }


async def run_mission(mission: AnyMission, ctx: SkillContext) -> MissionReport:
    rt = ctx.robot
    reports: list[StepReport] = []
    for i, step in enumerate(mission.steps):
        skill = SKILLS.create(step.skill, step=step)
        t0 = rt.now()
        _log_skill(ctx, i, skill.name, "start")
        ctx.progress(skill=skill.name, step_index=i, status="start")
        try:
            result = await rt.abortable(skill.run(ctx))
        except SKILL_ERRORS as e:
            result = SkillResult(False, f"{type(e).__name__}: {e}")
        except BaseException:
            await _safe_end(ctx)
            raise
        judge = await rt.outcome()
        reports.append(
            StepReport(
                i,
                skill.name,
                result.ok,
                result.detail,
                t0,
                rt.now(),
                to_jsonable(result.data),  # nested too: the servo's per-subgoal figures
                judge,
            )
        )
        _log_skill(ctx, i, skill.name, "ok" if result.ok else "failed", detail=result.detail)
        if not result.ok:
            failure = f"{mission.where(('steps', i))}: {skill.name} failed: {result.detail}"
            log.error("%s", failure)
            return MissionReport(False, reports, failure, await _safe_end(ctx))
    return MissionReport(True, reports)


async def _safe_end(ctx: SkillContext) -> str:
    """The runtime knows what "safe" means for its robot (drone: hold, then land)."""
    try:
        return await ctx.robot.safe_end()
    except (AutopilotError, FlightFault, TimeoutError) as e:  # a backstop: never mask the cause
        log.error("safe end failed: %s", e)
        return f"safe end failed: {e}"


def _log_skill(ctx: SkillContext, index: int, name: str, status: str, **extra: Any) -> None:
    if ctx.flightlog is not None:
        ctx.flightlog.skill(name, status, index=index, **extra)
