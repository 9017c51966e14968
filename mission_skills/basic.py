"""The hard-coded skills: takeoff, hold, goto, yaw, forward, land, rtl.

Motion skills run in offboard and command body velocity through the runtime; distances
and angles are measured from telemetry, durations on the autopilot's clock.
"""

from __future__ import annotations

import math

import numpy as np

from i2s_flight.frames import euler_to_matrix, wrap_angle
from i2s_flight.types import BodyVelocityCommand
from mission_skills import schema
from mission_skills.skill import SKILLS, SkillContext, SkillResult

TICK_S = 0.05  # skills refresh their command at 20 Hz (wall; every frame on a frame clock)
ALT_HOLD_GAIN = 1.0  # vz = gain * altitude error: pure velocity control drifts in altitude


def _yaw_rotation(yaw_rad: float) -> np.ndarray:
    return euler_to_matrix(0.0, 0.0, yaw_rad)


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
    """P-controller on position, capped at ``speed_m_s``, heading held."""
    rt = ctx.rt
    await _ensure_offboard(ctx)
    start = rt.now()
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
        v_ned = err_ned * min(1.0, speed_m_s / max(dist, 1e-6))
        v_ned = v_ned * min(1.0, dist / 0.5 + 0.2)  # slow down over the last half metre
        v_body = _yaw_rotation(t.yaw_rad).T @ v_ned
        yaw_rate = -1.0 * wrap_angle(t.yaw_rad - yaw_hold)
        rt.command(BodyVelocityCommand(v_body, yaw_rate, rt.now(), "goto"))
        await ctx.rt.tick(TICK_S)


ARM_TIMEOUT_S = 10.0


class Takeoff:
    name = "takeoff"

    def __init__(self, step: schema.Takeoff) -> None:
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


class Hold:
    name = "hold"

    def __init__(self, step: schema.Hold) -> None:
        self.step = step

    async def run(self, ctx: SkillContext) -> SkillResult:
        await _ensure_offboard(ctx)
        end = ctx.rt.now() + self.step.duration_s
        while ctx.rt.now() < end:
            ctx.rt.check()
            ctx.rt.hold("skill_hold")
            await ctx.rt.tick(TICK_S)
        return SkillResult(True, f"held {self.step.duration_s:.1f} s")


class Goto:
    name = "goto"

    def __init__(self, step: schema.Goto) -> None:
        self.step = step

    async def run(self, ctx: SkillContext) -> SkillResult:
        t = ctx.autopilot.telemetry()
        offset = np.asarray(self.step.offset_m, dtype=float)
        offset_ned = _yaw_rotation(t.yaw_rad) @ offset if self.step.frame == "body_frd" else offset
        timeout = self.step.effective_timeout_s
        return await _fly_to(
            ctx,
            t.p_ned_m + offset_ned,
            self.step.speed_m_s,
            self.step.acceptance_m,
            timeout,
            t.yaw_rad,
        )


class Yaw:
    name = "yaw"

    def __init__(self, step: schema.Yaw) -> None:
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


class Forward:
    """The hard-coded crossing: fly ``distance_m`` straight ahead at ``speed_m_s``,
    holding heading and altitude."""

    name = "forward"

    def __init__(self, step: schema.Forward) -> None:
        self.step = step

    async def run(self, ctx: SkillContext) -> SkillResult:
        rt = ctx.rt
        await _ensure_offboard(ctx)
        t0 = ctx.autopilot.telemetry()
        p0, yaw0, z0 = t0.p_ned_m.copy(), t0.yaw_rad, float(t0.p_ned_m[2])
        heading = _yaw_rotation(yaw0)[:, 0]
        start, timeout = rt.now(), self.step.effective_timeout_s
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
            speed = min(self.step.speed_m_s, max(0.15, remaining))
            v_ned = heading * speed
            v_ned[2] = ALT_HOLD_GAIN * (z0 - float(t.p_ned_m[2]))
            v_body = _yaw_rotation(t.yaw_rad).T @ v_ned
            yaw_rate = -1.0 * wrap_angle(t.yaw_rad - yaw0)
            rt.command(BodyVelocityCommand(v_body, yaw_rate, rt.now(), "forward"))
            await ctx.rt.tick(TICK_S)


class Land:
    name = "land"

    def __init__(self, step: schema.Land | None = None) -> None:
        self.timeout_s = step.timeout_s if step is not None else 60.0

    async def run(self, ctx: SkillContext) -> SkillResult:
        if ctx.rt.offboard:
            await ctx.rt.leave_offboard()
        await ctx.autopilot.land(timeout_s=self.timeout_s, wait=True)
        return SkillResult(True, "landed")


class Rtl:
    name = "rtl"

    def __init__(self, step: schema.Rtl) -> None:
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


for _cls, _name in (
    (Takeoff, "takeoff"),
    (Hold, "hold"),
    (Goto, "goto"),
    (Yaw, "yaw"),
    (Forward, "forward"),
    (Land, "land"),
    (Rtl, "rtl"),
):
    SKILLS.register(_name)(_cls)
