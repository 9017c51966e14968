"""The hard-coded skills: takeoff, hold, goto, yaw, forward, land, rtl, each with its step
model (the mission fields it takes), registered together in :data:`SKILLS`.

Motion skills run in offboard and command body velocity through the runtime; distances
and angles are measured from telemetry, durations on the autopilot's clock.
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import numpy as np
from pydantic import Field, model_validator

from i2s_flight.frames import wrap_angle, yaw_matrix
from i2s_flight.types import BodyVelocityCommand
from mission_skills.schema_base import PosFloat, _LocatedIssues, _Step
from mission_skills.skill import SKILLS, SkillContext, SkillResult

TICK_S = 0.05  # skills refresh their command at 20 Hz (wall; every frame on a frame clock)
#: A goto has arrived when the autopilot's own position is this close to the target (3D).
#: A real estimate wanders (PX4's was up to 1.2 m from the truth, and its goto timed out
#: 0.35-1.0 m short); on the strict shim (sitl/estimator.py) the reported position moves by
#: itself at ~0.1 m/s, which leaves a P loop 0.15-0.25 m short (0.21 m in test_arrival):
#: 0.15 m timed out on a vehicle holding within its estimator's noise.
GOTO_ACCEPTANCE_M = 0.3
#: Near the target the goto adds an integral of the error (1/s), up to GOTO_I_MAX_M_S: the
#: estimate's wander is a slowly varying push that a P loop whose gain shrinks near the
#: target cannot beat.
GOTO_I_GAIN = 0.3
GOTO_I_MAX_M_S = 0.3
GOTO_I_RADIUS_M = 0.4
ALT_HOLD_GAIN = 1.0  # vz = gain * altitude error: pure velocity control drifts in altitude


# ---------------------------------------------------------------------------- steps


class Takeoff(_Step):
    """Arm, climb to ``alt_m`` above home (None: the autopilot's takeoff altitude).

    Done when the autopilot says its climb is over (EXTENDED_SYS_STATE no longer TAKEOFF,
    where it sends one), the climb has stopped (|v_down| <= 0.3 m/s) and the height is
    within 0.5 m of the target (``i2s_flight.autopilot.base.at_takeoff_height``)."""

    skill: Literal["takeoff"]
    alt_m: PosFloat | None = None
    timeout_s: PosFloat = 30.0


class Hold(_Step):
    """Hover in place for ``duration_s`` (zero velocity: a real vehicle drifts with its
    estimate, 0.3-1.4 m in 3 s on PX4 SIH; the strict shim's drift is near the low end)."""

    skill: Literal["hold"]
    duration_s: PosFloat


class Goto(_Step):
    """Fly a relative offset: ``north_m/east_m/down_m`` (NED) or ``forward_m/right_m/down_m``
    (body, yaw-aligned at the start of the step). Arrived when the autopilot's reported
    position is within ``acceptance_m`` (3D, default :data:`GOTO_ACCEPTANCE_M` = 0.3 m)
    of the target."""

    skill: Literal["goto"]
    north_m: float | None = None
    east_m: float | None = None
    forward_m: float | None = None
    right_m: float | None = None
    down_m: float | None = None
    speed_m_s: PosFloat = 0.5
    acceptance_m: PosFloat = GOTO_ACCEPTANCE_M
    timeout_s: PosFloat | None = None
    """None: twice the straight-line time plus 10 s."""

    @model_validator(mode="after")
    def _one_frame(self) -> Goto:
        ned = [k for k in ("north_m", "east_m") if getattr(self, k) is not None]
        body = [k for k in ("forward_m", "right_m") if getattr(self, k) is not None]
        if ned and body:
            raise _LocatedIssues(
                [
                    (
                        (body[0],),
                        "use north_m/east_m/down_m (NED) or forward_m/right_m/down_m (body), "
                        f"not both; got {', '.join(ned + body)}",
                    )
                ]
            )
        if not ned and not body and self.down_m is None:
            raise ValueError(
                "needs an offset: north_m/east_m/down_m (NED) or forward_m/right_m/down_m (body)"
            )
        return self

    @property
    def frame(self) -> Literal["ned", "body_frd"]:
        return "body_frd" if self.forward_m is not None or self.right_m is not None else "ned"

    @property
    def offset_m(self) -> tuple[float, float, float]:
        """The offset in :attr:`frame`: (north, east, down) or (forward, right, down)."""
        if self.frame == "body_frd":
            return (self.forward_m or 0.0, self.right_m or 0.0, self.down_m or 0.0)
        return (self.north_m or 0.0, self.east_m or 0.0, self.down_m or 0.0)

    @property
    def effective_timeout_s(self) -> float:
        if self.timeout_s is not None:
            return self.timeout_s
        return 2.0 * math.dist((0.0, 0.0, 0.0), self.offset_m) / self.speed_m_s + 10.0


class Yaw(_Step):
    """Turn by ``angle_deg`` (positive: clockwise seen from above, as NED yaw) at ``rate_deg_s``."""

    skill: Literal["yaw"]
    angle_deg: Annotated[float, Field(ge=-360, le=360)]
    rate_deg_s: PosFloat = 30.0
    timeout_s: PosFloat | None = None
    """None: twice the turn time plus 5 s."""

    @property
    def effective_timeout_s(self) -> float:
        if self.timeout_s is not None:
            return self.timeout_s
        return 2.0 * abs(self.angle_deg) / self.rate_deg_s + 5.0


class Forward(_Step):
    """The hard-coded crossing: fly ``distance_m`` straight ahead at ``speed_m_s``; done
    when the autopilot's reported position has moved that far along the start heading
    (within the last 0.4 m an integral push beats the estimator's pull, as in goto)."""

    skill: Literal["forward"]
    distance_m: PosFloat
    speed_m_s: PosFloat
    timeout_s: PosFloat | None = None
    """None: twice the nominal time plus 10 s."""

    @property
    def effective_timeout_s(self) -> float:
        if self.timeout_s is not None:
            return self.timeout_s
        return 2.0 * self.distance_m / self.speed_m_s + 10.0


class Land(_Step):
    """Land where the vehicle is and wait until the autopilot reports landed
    (EXTENDED_SYS_STATE ON_GROUND, or unknown where it sends none) and disarmed: its own
    land detector, never a height (a real estimate reads 0.1-2 m off on the ground)."""

    skill: Literal["land"]
    timeout_s: PosFloat = 60.0


class Rtl(_Step):
    """Return to home and land there."""

    skill: Literal["rtl"]
    timeout_s: PosFloat = 120.0


# ---------------------------------------------------------------------------- skills


async def hold_for(ctx: SkillContext, duration_s: float) -> None:
    """Hold (zero velocity, through the governor) for ``duration_s`` on the robot's clock."""
    end = ctx.rt.now() + duration_s
    while ctx.rt.now() < end:
        ctx.rt.check()
        ctx.rt.hold("skill_hold")
        await ctx.rt.tick(TICK_S)


async def _ensure_offboard(ctx: SkillContext) -> None:
    if not ctx.rt.offboard:
        await ctx.rt.enter_offboard()


async def _fly_to(
    ctx: SkillContext,
    target_ned_m: np.ndarray,
    speed_m_s: float,
    acceptance_m: float,
    timeout_s: float,
    yaw_hold: float,
) -> SkillResult:
    """PI-controller on position (the I within GOTO_I_RADIUS_M), capped at ``speed_m_s``,
    heading held."""
    rt = ctx.rt
    await _ensure_offboard(ctx)
    start = last = rt.now()
    push_ned = np.zeros(3)  # the integral term, m/s
    while True:
        rt.check()
        t = ctx.autopilot.telemetry()
        err_ned = target_ned_m - t.p_ned_m
        dist = float(np.linalg.norm(err_ned))
        if dist <= acceptance_m:
            rt.hold("skill_hold")
            return SkillResult(True, f"reached within {dist:.2f} m")
        if rt.now() - start > timeout_s:
            rt.hold("skill_hold")
            return SkillResult(False, f"timeout after {timeout_s:.1f} s, {dist:.2f} m left")
        now = rt.now()
        if dist < GOTO_I_RADIUS_M:
            push_ned = push_ned + GOTO_I_GAIN * err_ned * (now - last)
            n = float(np.linalg.norm(push_ned))
            if n > GOTO_I_MAX_M_S:
                push_ned = push_ned * (GOTO_I_MAX_M_S / n)
        last = now
        v_ned = err_ned * min(1.0, speed_m_s / max(dist, 1e-6))
        v_ned = v_ned * min(1.0, dist / 0.5 + 0.2)  # slow down over the last half metre
        v_ned = v_ned + push_ned
        v_body = yaw_matrix(t.yaw_rad).T @ v_ned
        yaw_rate = -1.0 * wrap_angle(t.yaw_rad - yaw_hold)
        rt.command(BodyVelocityCommand(v_body, yaw_rate, rt.now(), "goto"))
        await ctx.rt.tick(TICK_S)


ARM_TIMEOUT_S = 10.0


class TakeoffSkill:
    name = "takeoff"

    def __init__(self, step: Takeoff) -> None:
        self.step = step

    async def run(self, ctx: SkillContext) -> SkillResult:
        ap = ctx.autopilot
        if not ap.telemetry().armed:
            # The armed state arrives with a HEARTBEAT after the ACK; on a loaded companion
            # computer (or CI box) 5 s was seen to run out.
            await ap.arm(timeout_s=ARM_TIMEOUT_S)
        await ap.takeoff(self.step.alt_m, timeout_s=self.step.timeout_s)
        await ctx.rt.enter_offboard()
        return SkillResult(True, f"at {ap.telemetry().height_m:.2f} m")


class HoldSkill:
    name = "hold"

    def __init__(self, step: Hold) -> None:
        self.step = step

    async def run(self, ctx: SkillContext) -> SkillResult:
        await _ensure_offboard(ctx)
        await hold_for(ctx, self.step.duration_s)
        return SkillResult(True, f"held {self.step.duration_s:.1f} s")


class GotoSkill:
    name = "goto"

    def __init__(self, step: Goto) -> None:
        self.step = step

    async def run(self, ctx: SkillContext) -> SkillResult:
        t = ctx.autopilot.telemetry()
        offset = np.asarray(self.step.offset_m, dtype=float)
        offset_ned = yaw_matrix(t.yaw_rad) @ offset if self.step.frame == "body_frd" else offset
        timeout = self.step.effective_timeout_s
        return await _fly_to(
            ctx,
            t.p_ned_m + offset_ned,
            self.step.speed_m_s,
            self.step.acceptance_m,
            timeout,
            t.yaw_rad,
        )


class YawSkill:
    name = "yaw"

    def __init__(self, step: Yaw) -> None:
        self.step = step

    async def run(self, ctx: SkillContext) -> SkillResult:
        rt = ctx.rt
        await _ensure_offboard(ctx)
        t0 = ctx.autopilot.telemetry()
        target = t0.yaw_rad + math.radians(self.step.angle_deg)
        rate = math.radians(self.step.rate_deg_s)
        start, timeout = rt.now(), self.step.effective_timeout_s
        z0 = float(t0.p_ned_m[2])
        while True:
            rt.check()
            t = ctx.autopilot.telemetry()
            err = wrap_angle(target - t.yaw_rad)
            if abs(err) < math.radians(2.0):
                rt.hold("skill_hold")
                return SkillResult(True, f"heading {math.degrees(t.yaw_rad):.1f} deg")
            if rt.now() - start > timeout:
                rt.hold("skill_hold")
                return SkillResult(False, f"timeout, {math.degrees(err):.1f} deg left")
            yaw_rate = float(np.clip(2.0 * err, -rate, rate))
            vz = ALT_HOLD_GAIN * (z0 - float(t.p_ned_m[2]))
            rt.command(BodyVelocityCommand(np.array([0.0, 0.0, vz]), yaw_rate, rt.now(), "yaw"))
            await ctx.rt.tick(TICK_S)


class ForwardSkill:
    """The hard-coded crossing: fly ``distance_m`` straight ahead at ``speed_m_s``,
    holding heading and altitude."""

    name = "forward"

    def __init__(self, step: Forward) -> None:
        self.step = step

    async def run(self, ctx: SkillContext) -> SkillResult:
        rt = ctx.rt
        await _ensure_offboard(ctx)
        t0 = ctx.autopilot.telemetry()
        p0, yaw0, z0 = t0.p_ned_m.copy(), t0.yaw_rad, float(t0.p_ned_m[2])
        heading = yaw_matrix(yaw0)[:, 0]
        start = last = rt.now()
        timeout = self.step.effective_timeout_s
        push_m_s = 0.0  # along the heading: the estimator's pull beat the 0.15 m/s floor
        while True:
            rt.check()
            t = ctx.autopilot.telemetry()
            travelled = float(heading @ (t.p_ned_m - p0))
            if travelled >= self.step.distance_m:
                rt.hold("skill_hold")
                return SkillResult(True, f"flew {travelled:.2f} m")
            if rt.now() - start > timeout:
                rt.hold("skill_hold")
                return SkillResult(
                    False, f"timeout after {travelled:.2f} m of {self.step.distance_m} m"
                )
            remaining = self.step.distance_m - travelled
            now = rt.now()
            if remaining < GOTO_I_RADIUS_M:  # the goto's integral, along the track
                push_m_s = min(push_m_s + GOTO_I_GAIN * remaining * (now - last), GOTO_I_MAX_M_S)
            last = now
            speed = min(self.step.speed_m_s, max(0.15, remaining)) + push_m_s
            v_ned = heading * speed
            v_ned[2] = ALT_HOLD_GAIN * (z0 - float(t.p_ned_m[2]))
            v_body = yaw_matrix(t.yaw_rad).T @ v_ned
            yaw_rate = -1.0 * wrap_angle(t.yaw_rad - yaw0)
            rt.command(BodyVelocityCommand(v_body, yaw_rate, rt.now(), "forward"))
            await ctx.rt.tick(TICK_S)


class LandSkill:
    name = "land"

    def __init__(self, step: Land | None = None) -> None:
        self.timeout_s = step.timeout_s if step is not None else 60.0

    async def run(self, ctx: SkillContext) -> SkillResult:
        if ctx.rt.offboard:
            await ctx.rt.leave_offboard()
        await ctx.autopilot.land(timeout_s=self.timeout_s, wait=True)
        return SkillResult(True, "landed")


class RtlSkill:
    name = "rtl"

    def __init__(self, step: Rtl) -> None:
        self.step = step

    async def run(self, ctx: SkillContext) -> SkillResult:
        if ctx.rt.offboard:
            await ctx.rt.leave_offboard()
        await ctx.autopilot.rtl()
        end = ctx.rt.now() + self.step.timeout_s
        while ctx.rt.now() < end:
            t = ctx.autopilot.telemetry()
            if not t.armed and not t.in_air:
                return SkillResult(True, "home and disarmed")
            await ctx.rt.tick(0.1)
        return SkillResult(False, f"not home after {self.step.timeout_s:.0f} s")


for _skill, _step in (
    (TakeoffSkill, Takeoff),
    (HoldSkill, Hold),
    (GotoSkill, Goto),
    (YawSkill, Yaw),
    (ForwardSkill, Forward),
    (LandSkill, Land),
    (RtlSkill, Rtl),
):
    SKILLS.register(_skill.name, step=_step, kinds=("drone",))(_skill)
