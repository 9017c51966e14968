"""``grasp``: the hard-coded skill after a reach (the arm's counterpart of the door's
``forward``): close the gripper, then lift straight up.

1. Stop, close the gripper and wait until the arm's state reports it closed
   (``gripper_timeout_s``).
2. Lift ``lift_m`` along the base's z (up) at ``speed_m_s``: each tick the base-up
   velocity is written in the wrist camera's axes (``R_cam_base @ (0, 0, v)``, a pure
   translation, so the camera's twist is the tool's) and commanded through the runtime,
   which governs it. The climb is measured on the camera's base-frame height; the speed
   tapers over the last centimetre so the arm stops at the height.
3. Stop.
"""

from __future__ import annotations

import asyncio
from typing import Annotated, Literal

import numpy as np
from pydantic import Field

from i2s_flight.types import Twist
from mission_skills.schema_base import PosFloat, _Step
from mission_skills.skill import SKILLS, ArmSurface, SkillContext, SkillResult

TICK_S = 1.0 / 30.0  # the runtime's twist rate: a fresh command every tick
TAPER_M = 0.01


def _arm(ctx: SkillContext) -> ArmSurface:
    rt = ctx.rt
    if not isinstance(rt, ArmSurface):
        raise ValueError(
            f"grasp needs an arm runtime (pose_base_cam, set_gripper), got {type(rt).__name__}"
        )
    return rt


def lift_twist(T_base_cam: np.ndarray, speed_m_s: float) -> Twist:
    """The wrist-camera twist that moves the camera (and the tool) straight up in base z."""
    R_base_cam = np.asarray(T_base_cam, dtype=np.float64)[:3, :3]
    return Twist(R_base_cam.T @ np.array([0.0, 0.0, speed_m_s]), np.zeros(3), "camera")


class Grasp(_Step):
    """Close the gripper, then lift ``lift_m`` straight up (base z) at ``speed_m_s``."""

    skill: Literal["grasp"]
    lift_m: Annotated[float, Field(ge=0)] = 0.05
    speed_m_s: PosFloat = 0.03
    gripper_timeout_s: PosFloat = 3.0
    """How long the gripper may take to report closed."""
    timeout_s: PosFloat | None = None
    """None: twice the lift time plus the gripper timeout plus 5 s."""

    @property
    def effective_timeout_s(self) -> float:
        if self.timeout_s is not None:
            return self.timeout_s
        return 2.0 * self.lift_m / self.speed_m_s + self.gripper_timeout_s + 5.0


@SKILLS.register("grasp", step=Grasp, kinds=("arm",))
class GraspSkill:
    name = "grasp"
    uses_camera = True  # the app opens the mission's camera only for such skills

    def __init__(self, step: Grasp) -> None:
        self.step = step

    async def run(self, ctx: SkillContext) -> SkillResult:
        rt, st = _arm(ctx), self.step
        if not rt.engaged:
            await rt.engage()
        start = rt.now()
        # 1. Close the gripper.
        rt.hold("skill_hold")
        if not await rt.set_gripper(True, timeout_s=st.gripper_timeout_s):
            rt.hold("skill_hold")
            return SkillResult(
                False, f"the gripper did not report closed within {st.gripper_timeout_s:g} s"
            )
        # 2. Lift.
        T0 = rt.pose_base_cam()
        if T0 is None:
            return SkillResult(False, "no arm state: cannot measure the lift")
        z0 = float(T0[2, 3])
        while True:
            rt.check()
            T = rt.pose_base_cam()
            assert T is not None
            climbed = float(T[2, 3]) - z0
            if climbed >= st.lift_m - 1e-3:
                rt.hold("skill_hold")
                return SkillResult(
                    True, f"gripper closed, lifted {climbed:.3f} m", {"lift_m": climbed}
                )
            if rt.now() - start > st.effective_timeout_s:
                rt.hold("skill_hold")
                return SkillResult(
                    False,
                    f"timeout after {st.effective_timeout_s:.1f} s, lifted {climbed:.3f} of {st.lift_m} m",
                )
            left = st.lift_m - climbed
            speed = st.speed_m_s * min(1.0, max(0.2, left / TAPER_M))
            rt.command_twist(lift_twist(T, speed), "grasp")
            ctx.progress(skill=self.name, status="lifting", lift_m=climbed)
            await asyncio.sleep(TICK_S)
