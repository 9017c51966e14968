"""``imagine_servo``'s ``arrival``: Algorithm 1's ``eps_p`` alone, or only where the
foresight does not say it is still on its way (``Subgoal.info["arrived"]``).

In 2 of 100 held-out strict-shim door flights of the shipped warp editor the loop ended by
eps_p 1.7-3.3 m from the door while the editor still asked for a 0.3-0.5 m step (its
subgoal within eps_phi of the view at once, so the vehicle did not move and the next
subgoal was alike); both failed. Flown
on the real shim (plain world), real MAVLink and the real Zenoh camera, in-process, with a
test foresight that hands back the view itself and says ``arrived`` as told. MAVLink
instance 173, Zenoh TCP 17874-17876.
"""

from __future__ import annotations

import asyncio
from pathlib import Path

import pytest

from i2s_flight.foresight.base import FORESIGHTS, Observation, Subgoal
from tests.app._flight import fly, mission_yaml, running_sim

pytestmark = pytest.mark.timeout(240)
BUDGET = 4


class StillForesight:
    """The view itself, with ``info["arrived"]`` as configured (None: no such key)."""

    name = "test-still"
    privileged = False

    def __init__(self, arrived: bool | None = None) -> None:
        self.arrived = arrived

    def reset(self) -> None:
        pass

    async def imagine(self, observation: Observation, prompt: str) -> Subgoal:
        info = {} if self.arrived is None else {"arrived": self.arrived}
        return Subgoal(observation.rgb.copy(), observation.frame.stamp_s, self.name, info)

    async def close(self) -> None:
        pass


if "test-still" not in FORESIGHTS:
    FORESIGHTS.register("test-still")(StillForesight)


def _servo_detail(tmp_path: Path, port: int, arrival: str, arrived: bool | None) -> str:
    said = "null" if arrived is None else str(arrived).lower()
    foresight = f"foresight:\n  backend: test-still\n  options: {{arrived: {said}}}"
    steps = f"""\
  - skill: takeoff
    alt_m: 1.2
  - skill: imagine_servo
    prompt: cross the door
    subgoal_budget: {BUDGET}
    servo_max_steps: 5
    arrival: {arrival}
    timeout_s: 60
  - skill: land
"""
    text = mission_yaml(steps, instance=173, zenoh_port=port, foresight=foresight)
    with running_sim(173, zenoh_port=port, world="plain", speed=3.0, seed=5):
        flight = asyncio.run(fly(text, tmp_path, timeout_s=150.0))
    assert flight.report is not None and flight.report.ok, flight.report
    step = flight.report.steps[1]
    assert step.skill == "imagine_servo"
    return step.detail


@pytest.mark.parametrize(
    ("arrival", "arrived", "port", "ends"),
    [
        ("eps_p", False, 17874, "arrived: subgoal 1"),  # the paper's test: alike subgoals
        ("foresight", False, 17875, f"subgoal budget {BUDGET} spent"),  # "not yet": go on
        ("foresight", None, 17876, "arrived: subgoal 1"),  # says nothing: eps_p decides
    ],
)
def test_eps_p_ends_the_loop_unless_the_foresight_says_it_has_not_arrived(
    tmp_path: Path, arrival: str, arrived: bool | None, port: int, ends: str
) -> None:
    detail = _servo_detail(tmp_path, port, arrival, arrived)
    assert detail.startswith(ends), detail
