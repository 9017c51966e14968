"""The paper's Algorithm 1: imagine a subgoal, servo to it, repeat until the subgoals stop
changing (the foresight "has arrived") or the subgoal budget is spent.

1. Imagine ``I_g`` from the current view and the prompt. The foresight may be slow or
   remote: it runs as a task while the vehicle holds and frames keep being acknowledged.
2. If ``I_g`` differs from the previous subgoal by less than ``eps_p``: arrived, done.
   With ``arrival: foresight``, only if the foresight does not say otherwise: a backend
   that knows whether it has arrived (``Subgoal.info["arrived"]``, the warp editors) and
   says it has not is asked again (two alike subgoals then mean a servo that did not move
   the vehicle: a half step 2 m from the wall is within ``eps_phi`` of the view at once).
3. Servo towards ``I_g`` (one controller step per frame, off the event loop) until the
   photometric error is below ``eps_phi`` or ``servo_max_steps`` steps have run.
4. Back to 1.

The skill is robot-agnostic: it drives any :class:`~mission_skills.skill.RobotRuntime`
(the drone's ``FlightRuntime``, the arm's ``ArmRuntime``). The runtime says which DoF the
controller solves in (``servo_dof``: a multirotor's 4, an arm's camera 6), gives the
attitude a 4-DoF solve needs (``servo_attitude``), the robot's other cameras for
multi-view foresight (``aux_frames``), and takes the controller's twist
(``command_twist``) through its governor.
"""

from __future__ import annotations

import asyncio
import math
import time
from typing import Any, Literal

import numpy as np
from pydantic import Field, model_validator

import i2s_flight.servo  # noqa: F401  (registers the controllers the step may name)
from i2s_flight.foresight.base import (
    ARRIVED,
    ForesightError,
    ForesightTimeout,
    Observation,
    Subgoal,
    subgoal_difference,
)
from i2s_flight.servo.base import CONTROLLERS, Controller, ServoObservation
from i2s_flight.servo.metrics import SubgoalServo, subgoal_servo
from i2s_flight.types import Frame
from mission_skills.schema_base import Name, PosFloat, PosInt, Prompt, _LocatedIssues, _Step
from mission_skills.schema_options import CONTROLLER_RUNTIME_ARGUMENTS, option_issues
from mission_skills.servo_inputs import ServoInputs, subgoal_tilt
from mission_skills.skill import SKILLS, ArmSurface, SkillContext, SkillResult

#: A subgoal that takes longer than this to imagine aborts the skill (then hold, land).
DEFAULT_FORESIGHT_TIMEOUT_S = 30.0
#: Consecutive controller failures (exceptions, NaN) tolerated before the skill aborts.
MAX_CONTROLLER_FAULTS = 5
#: The longest the wait for a subgoal holds back one frame's acknowledgement (so that the
#: loop still checks for faults and deadlines a few times a second).
_PACE_MAX_S = 0.25


async def imagine_holding(
    ctx: SkillContext, frame: Frame, prompt: str, deadline_s: float
) -> tuple[Subgoal, int]:
    """Imagine while holding; keep acknowledging frames so a lockstep sim runs on.
    Returns the subgoal and the index of the last frame handled (servoing starts after
    it: each frame is handled once)."""
    assert ctx.foresight is not None
    rt = ctx.robot
    rt.hold("skill_hold")
    own_pose = rt.pose_base_cam() if isinstance(rt, ArmSurface) else rt.camera_pose()
    observation = Observation(frame, rt.aux_frames(), own_pose)
    # Owned here: cancelled and awaited in the finally below, whatever way this ends.
    task = asyncio.create_task(ctx.foresight.imagine(observation, prompt), name="imagine")
    if rt.frame_clocked:
        try:
            return await _imagine_frozen(ctx, task, frame), frame.index
        finally:
            task.cancel()  # a no-op once it has finished
            await asyncio.gather(task, return_exceptions=True)
    timeout_s = min(ctx.foresight_timeout_s, max(0.0, deadline_s - rt.now()))
    start_wall, start_t = time.monotonic(), rt.now()
    last = frame.index
    rt.frame_done(frame)
    try:
        while not task.done():
            rt.check()
            # Both clocks: sim time may run faster or slower than the wall.
            if rt.now() - start_t > timeout_s and time.monotonic() - start_wall > min(
                timeout_s, 1.0
            ):
                raise ForesightTimeout(
                    f"foresight {ctx.foresight.name!r}: no subgoal within {timeout_s:.1f} s"
                )
            rt.hold("skill_hold")
            try:
                f = await rt.next_frame(last, timeout_s=0.1)
                last = f.index
                # A lockstep sim steps on at each acknowledgement: acknowledging at once
                # ran it 8x the wall clock (measured) while the subgoal was awaited, so the
                # wall-clock setpoint stream and its deceleration ramp were stretched
                # over that much sim time. No faster than the wall, as unread frames.
                ahead_s = (rt.now() - start_t) - (time.monotonic() - start_wall)
                if ahead_s > 0.0:
                    await asyncio.sleep(min(ahead_s, _PACE_MAX_S))
                rt.frame_done(f)
            except TimeoutError:
                await asyncio.sleep(0)
        return task.result(), last
    finally:
        task.cancel()  # a no-op once it has finished; a failure is retrieved either way
        await asyncio.gather(task, return_exceptions=True)


async def _imagine_frozen(
    ctx: SkillContext, task: asyncio.Future[Subgoal], frame: Frame
) -> Subgoal:
    """On a frame clock the simulator waits while the subgoal is imagined (it takes no
    sim time, so a slow machine flies the same flight); only the wall timeout holds."""
    assert ctx.foresight is not None
    timeout_s = ctx.foresight_timeout_s
    try:
        return await asyncio.wait_for(task, timeout_s)
    except TimeoutError:
        raise ForesightTimeout(
            f"foresight {ctx.foresight.name!r}: no subgoal within {timeout_s:.1f} s "
            f"(wall) for frame {frame.index}"
        ) from None


class ImagineServo(_Step):
    """The paper's Algorithm 1: imagine a subgoal, servo to it, repeat until the foresight
    "has arrived" (two successive subgoals closer than ``eps_p``) or the budget is spent."""

    skill: Literal["imagine_servo"]
    prompt: Prompt
    eps_p: PosFloat = 200.0
    """Successive-subgoal difference: MSE over pixels and channels of uint8 RGB."""
    eps_phi: PosFloat = 650.0
    """Photometric error ``sum (I - I*)^2 / (H * W)`` under which a subgoal is reached."""
    subgoal_budget: PosInt = 12
    timeout_s: PosFloat = 180.0
    controller: Name = "rtvs"
    controller_options: dict[str, Any] = Field(default_factory=dict)
    servo_max_steps: PosInt = 300
    """Control steps per subgoal before moving on to the next one."""
    arrival: Literal["eps_p", "foresight"] = "eps_p"
    """``eps_p``: the paper's test alone; ``foresight``: and not while the foresight says it
    has not arrived (module docstring, step 2)."""

    @model_validator(mode="after")
    def _controller_and_options(self) -> ImagineServo:
        # At load, with file:line: a bad name or option would otherwise fail in the air.
        if self.controller not in CONTROLLERS:
            known = ", ".join(CONTROLLERS.names())
            raise _LocatedIssues(
                [(("controller",), f"unknown {self.controller!r}; known: {known}")]
            )
        factory = CONTROLLERS.factory(self.controller)
        assert factory is not None  # in CONTROLLERS: checked above
        issues = option_issues(
            "controller",
            self.controller,
            factory,
            self.controller_options,
            ("controller_options",),
            CONTROLLER_RUNTIME_ARGUMENTS,
        )
        if issues:
            raise _LocatedIssues(issues)
        return self


@SKILLS.register("imagine_servo", step=ImagineServo, kinds=("drone", "arm"))
class ImagineServoSkill:
    name = "imagine_servo"
    uses_camera = True  # the app opens the mission's camera only for such skills

    def __init__(self, step: ImagineServo) -> None:
        self.step = step

    def make_controller(self, ctx: SkillContext) -> Controller:
        return CONTROLLERS.create(
            self.step.controller,
            dof=ctx.robot.servo_dof(),
            seed=ctx.seed,
            **self.step.controller_options,
        )

    async def run(self, ctx: SkillContext) -> SkillResult:
        if ctx.foresight is None:
            return SkillResult(
                False, "imagine_servo needs a foresight backend (mission: foresight:)"
            )
        rt, st = ctx.robot, self.step
        if not rt.engaged:
            await rt.engage()
        controller = self.make_controller(ctx)
        controller.reset(ctx.seed)
        deadline = rt.now() + st.timeout_s
        previous: Subgoal | None = None
        total_steps, last_index = 0, -1
        servo: list[SubgoalServo] = []
        with rt.consume_frames():
            for k in range(st.subgoal_budget):
                if rt.now() > deadline:
                    rt.hold("skill_hold")
                    return SkillResult(
                        False, f"timeout after {st.timeout_s:.0f} s at subgoal {k}", {"subgoals": k}
                    )
                frame = await rt.next_frame(last_index)
                R_level_body_input = rt.servo_attitude()  # the tilt an edit of it keeps
                ctx.progress(
                    skill=self.name,
                    subgoal=k,
                    subgoals=st.subgoal_budget,
                    eps_phi=st.eps_phi,
                    status="imagining",
                )
                try:
                    subgoal, last_index = await imagine_holding(ctx, frame, st.prompt, deadline)
                except ForesightError as e:
                    rt.hold("skill_hold")
                    raise rt.fault("foresight", str(e)) from e
                if ctx.run is not None:
                    await asyncio.to_thread(ctx.run.save_image, "subgoals", f"{k:03d}", subgoal.rgb)
                diff = subgoal_difference(previous, subgoal) if previous is not None else math.inf
                if ctx.flightlog is not None:
                    ctx.flightlog.write(
                        "subgoal",
                        t_s=rt.now(),
                        subgoal=k,
                        difference=diff,
                        source=subgoal.source,
                        info=subgoal.info,
                        eps_phi=st.eps_phi,
                    )
                if diff < st.eps_p and _arrival_allowed(st.arrival, subgoal):
                    rt.hold("skill_hold")
                    return SkillResult(
                        True,
                        f"arrived: subgoal {k} differs by {diff:.0f} < eps_p {st.eps_p:g}",
                        _result_data(k, servo),
                    )
                previous = subgoal
                inputs = ServoInputs(controller, rt, subgoal_tilt(subgoal, R_level_body_input))
                last_index, figures = await self._servo(
                    ctx, controller, subgoal, k, total_steps, deadline, last_index, inputs
                )
                total_steps += figures.steps
                servo.append(figures)
                reached = rt.latest_frame
                if ctx.run is not None and reached is not None:
                    await asyncio.to_thread(ctx.run.save_image, "reached", f"{k:03d}", reached.rgb)
        rt.hold("skill_hold")
        return SkillResult(
            True,
            f"subgoal budget {st.subgoal_budget} spent",
            _result_data(st.subgoal_budget, servo),
        )

    async def _servo(
        self,
        ctx: SkillContext,
        controller: Controller,
        subgoal: Subgoal,
        k: int,
        step0: int,
        deadline: float,
        after_index: int,
        inputs: ServoInputs,
    ) -> tuple[int, SubgoalServo]:
        """Servo to one subgoal: (the last frame's index, its figures)."""
        rt, st = ctx.robot, self.step
        faults = 0
        pes: list[float] = []
        vs: list[list[float]] = []
        ts: list[float] = []
        last_index = after_index
        for n in range(1, st.servo_max_steps + 1):
            rt.check()
            if rt.now() > deadline:
                break
            frame = await rt.next_frame(last_index)
            last_index = frame.index
            prev_frame, kw = inputs.step(frame)
            obs = ServoObservation(current=frame, goal_rgb=subgoal.rgb, previous=prev_frame)
            try:
                out = await asyncio.to_thread(controller.step, obs, **kw)
                if not np.all(np.isfinite(out.twist.as_vector())):
                    raise ValueError(
                        f"controller {controller.name!r} returned a non-finite twist {out.twist}"
                    )
                # Reached (or out of steps): hold instead of the last twist, and before the
                # frame is acknowledged, so a lockstep sim never steps on with it.
                done = out.photometric_error < st.eps_phi or n == st.servo_max_steps
                if done:
                    rt.hold("skill_hold")
                else:
                    rt.command_twist(out.twist, "servo")
            except ValueError as e:
                faults += 1
                rt.hold("skill_hold")
                rt.fault("controller", str(e))
                rt.frame_done(frame)
                if faults >= MAX_CONTROLLER_FAULTS:
                    raise rt.fault("controller", f"{faults} consecutive failures; last: {e}") from e
                continue
            faults = 0
            rt.frame_done(frame)
            pe = out.photometric_error
            pes.append(pe)
            vs.append(out.twist.v_m_s.tolist())
            ts.append(rt.now())
            if ctx.flightlog is not None:
                ctx.flightlog.servo(
                    step=step0 + n,
                    subgoal=k,
                    photometric_error=pe,
                    twist=out.twist,
                    t_s=ts[-1],
                    timings_s=out.timings_s,
                    info=out.info,
                )
            ctx.progress(skill=self.name, subgoal=k, pe=pe, step=n, status="servoing")
            if done:
                break
        rt.hold("skill_hold")
        return last_index, subgoal_servo(k, pes, vs, ts, st.eps_phi)


def _arrival_allowed(arrival: str, subgoal: Subgoal) -> bool:
    """May ``eps_p`` end the loop here (``arrival``: the step's field)?"""
    return arrival == "eps_p" or subgoal.info.get(ARRIVED) is not False


def _result_data(subgoals: int, servo: list[SubgoalServo]) -> dict[str, Any]:
    """The step's data: subgoals, last errors and each subgoal's convergence figures."""
    return {
        "subgoals": subgoals,
        "pe": [s.final_pe for s in servo],
        "servo": [s.to_json() for s in servo],
        "servo_s": sum(s.duration_s for s in servo),
    }
