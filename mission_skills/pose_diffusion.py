"""The paper's Pose-Diffusion baseline as a skill: each frame, sample the next action from
the policy and fly it as a velocity, until the policy says "arrived" or the steps run out.

1. Hold, load the policy from ``model_dir`` (off the event loop; torch is imported here,
   not when the skill is registered), engage.
2. Per frame: sample the next action (camera frame: translation, rotation) from the
   current image, off the event loop; as a camera twist, ``action / step_time_s`` with the
   speed and turn rate capped; projected onto the DoF the robot flies (``servo_dof``: a
   multirotor's 4, least squares, as Cam-Axis does) and commanded through the runtime's
   governor. The flight log's ``servo`` records carry the twist and the photometric error
   between consecutive frames (NaN on the first).
3. Arrived: the sampled translation stays below ``stop_translation_m`` for
   :data:`ARRIVED_STEPS` frames in a row (the policy learned a zero action on the
   demonstrations' last frame). Else ``max_steps`` frames, or ``timeout_s`` fails the step.
"""

from __future__ import annotations

import asyncio
import gc
import math
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import Field, field_validator

from i2s_flight.policy.actions import camera_twist_from_action
from i2s_flight.servo.photometric import photometric_error
from i2s_flight.types import Frame
from mission_skills.schema_base import PosFloat, PosInt, _Step
from mission_skills.skill import SKILLS, SkillContext, SkillResult

#: Consecutive small actions that mean "arrived".
ARRIVED_STEPS = 3
#: Consecutive policy failures (bad image, non-finite action) tolerated before aborting.
MAX_POLICY_FAULTS = 5


def _load(model_dir: str) -> Any:
    from i2s_flight.policy.pose_diffusion import PoseDiffusionPolicy

    policy = PoseDiffusionPolicy.load(model_dir)
    # torch leaves ~10^5 objects; freezing them keeps later full collections from stalling
    # the event loop (as the ip2p foresight does at load).
    gc.freeze()
    return policy


def _generator(seed: int) -> Any:
    import torch

    return torch.Generator().manual_seed(seed)


class PoseDiffusion(_Step):
    """The paper's Pose-Diffusion baseline: a policy trained on the demonstrations
    (``i2s-flight train-policy``) samples the next camera motion from each frame; flown as
    ``motion / step_time_s`` (speed and turn rate capped) until its translation stays below
    ``stop_translation_m`` for a few frames (arrived) or ``max_steps`` frames have run."""

    skill: Literal["pose_diffusion"]
    model_dir: Annotated[str, Field(min_length=1)]
    """The policy folder (``OUT/model`` of ``i2s-flight train-policy``: config.json, model.safetensors)."""
    max_steps: PosInt = 900
    sample_steps: PosInt = 10
    """DDIM denoising steps per action."""
    stop_translation_m: PosFloat = 0.1
    step_time_s: PosFloat = 1.0
    """The time one predicted motion (one demonstration step) is flown in."""
    max_speed_m_s: PosFloat = 0.5
    max_rate_rad_s: PosFloat = 0.8
    timeout_s: PosFloat = 120.0

    @field_validator("model_dir")
    @classmethod
    def _model_folder(cls, v: str) -> str:
        # Checked before take-off: a missing model would otherwise fail in the air.
        try:
            folder = Path(v).expanduser()
        except RuntimeError:  # ~nosuchuser/...: no home to expand to
            raise ValueError(f"cannot expand the home folder in {v!r}") from None
        if not (folder / "config.json").is_file():
            raise ValueError(f"no pose-diffusion model folder (with config.json) at {v!r}")
        return v


@SKILLS.register("pose_diffusion", step=PoseDiffusion, kinds=("drone",))
class PoseDiffusionSkill:
    name = "pose_diffusion"
    uses_camera = True  # the app opens the mission's camera only for such skills

    def __init__(self, step: PoseDiffusion) -> None:
        self.step = step

    async def run(self, ctx: SkillContext) -> SkillResult:
        rt, st = ctx.robot, self.step
        # 1. The policy, loaded while the robot holds.
        rt.hold("skill_hold")
        policy = await rt.abortable(asyncio.to_thread(_load, st.model_dir))
        space = policy.config.action_space
        generator = _generator(ctx.seed)
        if not rt.engaged:
            await rt.engage()
        dof = rt.servo_dof()
        deadline = rt.now() + st.timeout_s
        previous: Frame | None = None
        last_index, small, faults, n = -1, 0, 0, 0
        with rt.consume_frames():
            for n in range(1, st.max_steps + 1):
                rt.check()
                if rt.now() > deadline:
                    rt.hold("skill_hold")
                    return SkillResult(
                        False, f"timeout after {st.timeout_s:.0f} s at step {n}", {"steps": n}
                    )
                frame = await rt.next_frame(last_index)
                last_index = frame.index
                # 2. Sample, turn into a governed twist.
                try:
                    actions = await asyncio.to_thread(
                        policy.act, frame.rgb, st.sample_steps, generator
                    )
                    action = actions[0]
                    v_cam = camera_twist_from_action(
                        action, space, st.step_time_s, st.max_speed_m_s, st.max_rate_rad_s
                    )
                    twist = dof.to_twist(dof.project_camera_twist(v_cam))
                    rt.command_twist(twist, "servo")
                except ValueError as e:
                    faults += 1
                    rt.hold("skill_hold")
                    rt.fault("policy", str(e))
                    rt.frame_done(frame)
                    if faults >= MAX_POLICY_FAULTS:
                        raise rt.fault("policy", f"{faults} consecutive failures; last: {e}") from e
                    continue
                faults = 0
                rt.frame_done(frame)
                pe = (
                    photometric_error(frame.rgb, previous.rgb)
                    if previous is not None and previous.rgb.shape == frame.rgb.shape
                    else math.nan
                )
                translation_m = float(np.linalg.norm(action[:3]))
                if ctx.flightlog is not None:
                    ctx.flightlog.servo(
                        step=n,
                        subgoal=0,
                        photometric_error=pe,
                        twist=twist,
                        t_s=rt.now(),
                        action=action.tolist(),
                        action_translation_m=translation_m,
                    )
                ctx.progress(skill=self.name, subgoal=0, pe=pe, step=n, status="acting")
                previous = frame
                # 3. Arrived?
                small = small + 1 if translation_m < st.stop_translation_m else 0
                if small >= ARRIVED_STEPS:
                    rt.hold("skill_hold")
                    return SkillResult(
                        True,
                        f"arrived: {small} actions below {st.stop_translation_m:g} m at step {n}",
                        {"steps": n},
                    )
        rt.hold("skill_hold")
        return SkillResult(True, f"max_steps {st.max_steps} spent", {"steps": n})
