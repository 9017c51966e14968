"""The reach tasks on the real simulated arm: every task on 10 seeds starts collision-free
with its target in view, and the true-pose PBVS expert, through ``apply_cam_twist``,
reaches the paper's success test within a few seconds of sim time without touching
anything (so every pre-grasp pose is reachable and the twist control works)."""

from __future__ import annotations

import numpy as np
import pytest

from manipulation.expert import pbvs_twist
from manipulation.poses import T_from_list, pose_error
from manipulation.tasks import TASKS, get_task
from manipulation.xarm_sim import XArmSim

pytest.importorskip("pybullet")

TASK_NAMES = ["charger", "red_cube", "sorter_round", "stack_top", "window"]
SEEDS = range(10)
DT = 1.0 / 30.0
MAX_SIM_S = 6.0


@pytest.fixture(scope="module")
def sim():
    s = XArmSim("red_cube", 0)
    yield s
    s.close()


def test_registry_lists_the_five_tasks_and_names_them_on_error() -> None:
    assert TASKS.names() == TASK_NAMES
    prompts = [get_task(n).prompt for n in TASK_NAMES]
    assert len(set(prompts)) == 5 and all(p.startswith("reach the ") for p in prompts)
    with pytest.raises(KeyError, match="unknown reach task 'door'; known: charger, red_cube"):
        get_task("door")


@pytest.mark.parametrize("task", TASK_NAMES)
def test_expert_reaches_every_seed_without_collision(sim: XArmSim, task: str) -> None:
    steps = []
    for seed in SEEDS:
        info = sim.reset(task, seed)
        # The start: as world_info says, collision-free, 15-30 cm and <= 15 deg away,
        # the target in view.
        T0, G = sim.T_base_cam(), T_from_list(info["T_base_cam_goal"])
        np.testing.assert_allclose(T0, T_from_list(info["T_base_cam_start"]), atol=1e-4)
        lin, rot = pose_error(T0, G)
        assert 0.15 - 1e-3 <= lin <= 0.30 + 1e-3, (seed, lin)
        assert rot <= 2 * np.sin(np.radians(15.0) / 4) + 1e-6, (seed, rot)  # |q - q*| of 15 deg
        assert not sim.model.contacts(sim._scene.body_names), seed
        target = next(o for o in info["objects"] if o["name"] == info["target"])
        assert sim.cameras["wrist"].sees(T0, np.array(target["p_m"]), 0.0), (seed, target)
        assert info["prompt"] == get_task(task).prompt
        # The PBVS expert on the true pose.
        j = sim.judge()
        while j["status"] == "running" and sim.t_s < MAX_SIM_S:
            sim.apply_cam_twist(pbvs_twist(sim.T_base_cam(), G), DT)
            j = sim.judge()
        assert j["status"] == "reached", (task, seed, j)
        assert sim.state().contacts == ()
        steps.append(round(sim.t_s / DT))
    print(f"{task}: steps to reach (1/30 s each): {steps}")
