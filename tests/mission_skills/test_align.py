"""The ``align`` skill flown on the real shim (strict: the estimate drifts), real MAVLink and
the real Zenoh camera, in-process (tests/app/_flight.py).

The foresight here is a test double that knows where the camera truly is (the frames'
``pose_true``) and reports, as the warp editor does, the camera move to a fixed target
pose: so each look's "step left" in the flight log is the true remaining error, and the
test can hold the skill to it. MAVLink instance 172, Zenoh TCP 17872-17873.
"""

from __future__ import annotations

import asyncio
import math
from pathlib import Path

import numpy as np
import pytest

from i2s_flight.foresight.base import FORESIGHTS, Observation, Subgoal
from i2s_flight.foresight.oracle import camera_heading_elevation
from i2s_flight.frames import quat_to_matrix, wrap_angle
from mission_skills.schema import parse_mission
from mission_skills.schema_base import MissionError
from tests.app._flight import fly, mission_yaml, running_sim

pytestmark = pytest.mark.timeout(240)


class TargetForesight:
    """Reports the true camera move to ``target_ned_m`` at ``heading_deg`` (no image edit)."""

    name = "test-target"
    privileged = True

    def __init__(self, target_ned_m: list[float], heading_deg: float) -> None:
        self.target = np.asarray(target_ned_m, dtype=np.float64)
        self.heading = math.radians(heading_deg)

    def reset(self) -> None:
        pass

    async def imagine(self, observation: Observation, prompt: str) -> Subgoal:
        pose = observation.frame.pose_true
        assert pose is not None
        R = quat_to_matrix(pose.q_wxyz)
        t_cam = R.T @ (self.target - pose.p_m)
        h, _ = camera_heading_elevation(R)
        info = {"t_m": t_cam.tolist(), "dyaw_deg": math.degrees(wrap_angle(self.heading - h))}
        return Subgoal(observation.rgb.copy(), observation.frame.stamp_s, self.name, info)

    async def close(self) -> None:
        pass


if "test-target" not in FORESIGHTS:
    FORESIGHTS.register("test-target")(TargetForesight)


def _looks(flight: object) -> list[dict[str, float]]:
    return [
        r
        for r in flight.records("event")  # type: ignore[attr-defined]
        if r.get("message") == "align: the step left"
    ]


def test_align_takes_the_steps_the_foresight_says_are_left(tmp_path: Path) -> None:
    # From the take-off pose (the plain world's origin, heading north), the target is
    # 0.45 m to the right and 0.2 m ahead, turned 12 deg left: the offsets the servo left in
    # front of the doors it failed to cross.
    foresight = """\
foresight:
  backend: test-target
  options: {target_ned_m: [0.3, 0.45, -1.2], heading_deg: -12.0}"""
    steps = """\
  - skill: takeoff
    alt_m: 1.2
  - skill: align
    prompt: cross the door
    max_moves: 4
    tolerance_m: 0.06
    tolerance_deg: 2.5
  - skill: land
"""
    text = mission_yaml(steps, instance=172, zenoh_port=17872, foresight=foresight)
    with running_sim(172, zenoh_port=17872, world="plain", speed=3.0, seed=3):
        flight = asyncio.run(fly(text, tmp_path, timeout_s=150.0))
    assert flight.error is None, flight.error
    assert flight.report is not None and flight.report.ok, flight.report
    looks = _looks(flight)
    assert len(looks) >= 2, looks  # it looked, moved, looked again
    first, last = looks[0], looks[-1]
    assert first["right_m"] > 0.35 and first["dyaw_deg"] < -10.0, first
    # Done: the true step left is within the tolerances; every move shrank it.
    assert abs(last["right_m"]) < 0.06 and abs(last["dyaw_deg"]) < 2.5, looks
    sideways = [abs(r["right_m"]) for r in looks]
    assert all(b < a for a, b in zip(sideways, sideways[1:], strict=False)), sideways
    # Every align command went out through the governor, within its speed limit.
    sent = [r["sent"] for r in flight.setpoints() if r["source"] == "align"]
    assert sent and max(math.hypot(*s["v_level_frd_m_s"][:2]) for s in sent) <= 0.2 + 1e-9


def test_align_with_a_foresight_that_knows_no_motion_is_skipped(tmp_path: Path) -> None:
    # The shipped door mission flown with --foresight final-image or an InstructPix2Pix
    # model: align says why it did nothing, sends nothing, and the mission goes on.
    foresight = "foresight:\n  backend: test-echo\n  options: {}"
    steps = """\
  - skill: takeoff
    alt_m: 1.2
  - skill: align
    prompt: cross the door
  - skill: land
"""
    text = mission_yaml(steps, instance=172, zenoh_port=17873, foresight=foresight)
    with running_sim(172, zenoh_port=17873, world="plain", speed=3.0, seed=3):
        flight = asyncio.run(fly(text, tmp_path, timeout_s=120.0))
    assert flight.report is not None and flight.report.ok, flight.report
    align = flight.report.steps[1]
    assert align.skill == "align" and "gives no camera motion" in align.detail, align
    assert not [r for r in flight.setpoints() if r["source"] == "align"]
    assert flight.foresight.calls == 1  # one look


@pytest.mark.parametrize(
    ("line", "message"),
    [
        ("prompt: cross the door\n    max_moves: 0", "max_moves"),
        ("prompt: cross the door\n    tolerance_m: -0.1", "tolerance_m"),
        ("prompt: '  '", "blank"),
        ("prompt: cross the door\n    speed: 0.2", "speed"),  # unknown (speed_m_s is meant)
    ],
)
def test_a_bad_align_step_is_refused_at_load(line: str, message: str) -> None:
    steps = f"""\
  - skill: takeoff
  - skill: align
    {line}
"""
    text = mission_yaml(steps, instance=172, foresight="foresight: {backend: oracle}")
    with pytest.raises(MissionError, match=message):
        parse_mission(text, source="m.yaml")
