"""``align``: before the hard-coded crossing, take the few last steps the foresight says are
left, by its own numbers, instead of an image servo that cannot see them.

Why: in front of the door the servo stops where the foresight's subgoal no longer moves
the view (Algorithm 1's ``eps_p``, or the warp editor's ``arrive_wall_m``), and a warp
subgoal of the door wall moves the view alike for a sideways slide and a turn (one plane,
seen face on). On the strict shim, 11 of the shipped model's 14 failures in 100 held-out
rooms came in the forward skill; in 7 of them the vehicle had stopped 0.3-0.6 m beside
the door's axis, and in 6 of those the editor's predicted step pointed the right way.
So: look, take the foresight's predicted step (the camera move of
:func:`~i2s_flight.foresight.base.subgoal_motion`) in the horizontal plane with its turn,
look again, up to ``max_moves`` times, until the step left is shorter than
``tolerance_m`` sideways and ``tolerance_deg`` in heading.

Each move is flown as body velocity through the runtime's governor and measured by
integrating the autopilot's velocity estimate (a real position estimate wanders by itself,
0.1 m/s on the strict shim, as much as the move), with the altitude held; then the vehicle
holds ``settle_s`` so that the next look is of a level, still camera. A move is clipped to
``max_move_m``: the editor's steps are 0.6 m, a longer one is a misreading.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np

from i2s_flight.command_source import CommandSource
from i2s_flight.foresight.base import ForesightError, subgoal_motion
from i2s_flight.frames import wrap_angle, yaw_matrix
from i2s_flight.types import BodyVelocityCommand
from mission_skills.basic import ALT_HOLD_GAIN, TICK_S, hold_for
from mission_skills.imagine_servo import imagine_holding
from mission_skills.schema_base import PosFloat, PosInt, Prompt, _Step
from mission_skills.skill import SKILLS, SkillContext, SkillResult

#: A move is over when the integrated displacement is this close to it (m) and the heading
#: within MOVE_DONE_RAD.
MOVE_DONE_M = 0.03
MOVE_DONE_RAD = math.radians(1.5)
MOVE_GAIN = 0.8  # commanded speed per metre left, 1/s (the vehicle lags ~0.65 s)
MOVE_MIN_SPEED_M_S = 0.05  # the tail of the P law would take seconds for centimetres
YAW_GAIN = 2.0  # yaw rate per radian left, 1/s
#: The flight log's ``event`` messages of each look (one imagine each).
STEP_LEFT = "align: the step left"
NO_MOTION = "align: the foresight gives no camera motion"


class Align(_Step):
    """Take the foresight's predicted last steps (module docstring): look, move by the
    step sideways and forward with its turn, look again; done when the step left is below
    ``tolerance_m`` sideways and ``tolerance_deg``, or after ``max_moves`` moves."""

    skill: Literal["align"]
    prompt: Prompt
    """The foresight's prompt (that of the imagine_servo step before it)."""
    max_moves: PosInt = 3
    tolerance_m: PosFloat = 0.08
    tolerance_deg: PosFloat = 3.0
    max_move_m: PosFloat = 0.6
    speed_m_s: PosFloat = 0.2
    rate_deg_s: PosFloat = 20.0
    settle_s: PosFloat = 1.0
    move_timeout_s: PosFloat = 8.0
    """One move; when it runs out the vehicle holds and looks again."""
    timeout_s: PosFloat = 60.0


@SKILLS.register("align", step=Align, kinds=("drone",))
class AlignSkill:
    name = "align"
    uses_camera = True  # the app opens the mission's camera only for such skills

    def __init__(self, step: Align) -> None:
        self.step = step

    async def run(self, ctx: SkillContext) -> SkillResult:
        if ctx.foresight is None:
            return SkillResult(False, "align needs a foresight backend (mission: foresight:)")
        rt, st = ctx.rt, self.step
        if not rt.engaged:
            await rt.engage()
        deadline = rt.now() + st.timeout_s
        R_body_cam = np.asarray(rt.T_body_cam, dtype=np.float64)[:3, :3]
        last_index = -1
        moves: list[dict[str, float]] = []
        for k in range(st.max_moves + 1):
            await hold_for(ctx, st.settle_s)  # the next look is of a level, still camera
            with rt.consume_frames():
                frame = await rt.next_frame(last_index)
                try:
                    subgoal, last_index = await imagine_holding(ctx, frame, st.prompt, deadline)
                except ForesightError as e:
                    rt.hold("skill_hold")
                    raise rt.fault("foresight", str(e)) from e
            motion = subgoal_motion(subgoal)
            if motion is None:
                # The shipped mission flown with a foresight that paints pixels (ip2p, the
                # final image): nothing to align by, so the mission goes on as without it.
                if ctx.flightlog is not None:
                    ctx.flightlog.write("event", t_s=rt.now(), message=NO_MOTION, look=k)
                rt.hold("skill_hold")
                return SkillResult(
                    True,
                    f"skipped: foresight {ctx.foresight.name!r} gives no camera motion with "
                    "its subgoals (warp and oracle do)",
                    {"moves": []},
                )
            t_body = R_body_cam @ motion.t_cam_m
            d_body = np.array([t_body[0], t_body[1]])  # forward, right; the height is held
            lateral_m = abs(float(t_body[1]))
            dyaw = motion.dyaw_rad
            if ctx.flightlog is not None:
                ctx.flightlog.write(
                    "event",
                    t_s=rt.now(),
                    message=STEP_LEFT,
                    look=k,
                    forward_m=round(float(t_body[0]), 4),
                    right_m=round(float(t_body[1]), 4),
                    dyaw_deg=round(math.degrees(dyaw), 2),
                )
            if lateral_m < st.tolerance_m and abs(dyaw) < math.radians(st.tolerance_deg):
                return SkillResult(True, f"aligned after {k} moves", {"moves": moves})
            if k == st.max_moves or rt.now() > deadline:
                break
            n = float(np.linalg.norm(d_body))
            if n > st.max_move_m:
                d_body = d_body * (st.max_move_m / n)
            reached = await self._move(
                ctx, d_body, dyaw, min(st.move_timeout_s, deadline - rt.now())
            )
            moves.append(
                {
                    "forward_m": float(d_body[0]),
                    "right_m": float(d_body[1]),
                    "dyaw_deg": math.degrees(dyaw),
                    "reached": float(reached),
                }
            )
        rt.hold("skill_hold")
        return SkillResult(
            True,
            f"{len(moves)} moves; the step left: {lateral_m:.2f} m sideways, "
            f"{math.degrees(dyaw):.1f} deg",
            {"moves": moves},
        )

    async def _move(
        self, ctx: SkillContext, d_body_m: np.ndarray, dyaw_rad: float, timeout_s: float
    ) -> bool:
        """Fly the horizontal displacement ``d_body_m`` (forward, right, in the body frame
        at the start) and turn by ``dyaw_rad``; True when done within ``timeout_s``."""
        rt, st = ctx.rt, self.step
        t0 = ctx.autopilot.telemetry()
        d_ned = (yaw_matrix(t0.yaw_rad) @ np.array([d_body_m[0], d_body_m[1], 0.0]))[:2]
        yaw_target, z0 = t0.yaw_rad + dyaw_rad, float(t0.p_ned_m[2])
        moved = np.zeros(2)
        start = last = rt.now()
        rate = math.radians(st.rate_deg_s)
        while True:
            rt.check()
            t, now = ctx.autopilot.telemetry(), rt.now()
            moved = moved + np.asarray(t.v_ned_m_s[:2], dtype=np.float64) * (now - last)
            last = now
            err = d_ned - moved
            dist = float(np.linalg.norm(err))
            yaw_err = wrap_angle(yaw_target - t.yaw_rad)
            if dist < MOVE_DONE_M and abs(yaw_err) < MOVE_DONE_RAD:
                rt.hold("skill_hold")
                return True
            if now - start > timeout_s:
                rt.hold("skill_hold")
                return False
            speed = (
                0.0
                if dist < MOVE_DONE_M
                else min(st.speed_m_s, max(MOVE_MIN_SPEED_M_S, MOVE_GAIN * dist))
            )
            v_xy = err / max(dist, 1e-9) * speed
            v_ned = np.array([v_xy[0], v_xy[1], ALT_HOLD_GAIN * (z0 - float(t.p_ned_m[2]))])
            v_body = yaw_matrix(t.yaw_rad).T @ v_ned
            yaw_rate = float(np.clip(YAW_GAIN * yaw_err, -rate, rate))
            rt.command(BodyVelocityCommand(v_body, yaw_rate, now, CommandSource.ALIGN))
            await rt.tick(TICK_S)
