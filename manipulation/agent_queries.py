"""What a simulated arm adds to the Arm protocol (:class:`SimulatedArm`), and its
queryables (privileged, sim only): render at a pose, world, reset.

- ``i2s/<arm>/render/wrist``: request ``encode_pose(Pose(base -> cam_wrist))``, reply the
  wrist frame rendered there (``encode_frame``, stamped with the agent clock).
- ``i2s/<arm>/world``: the world JSON of the current episode.
- ``i2s/<arm>/reset``: request JSON ``{"task": ..., "seed": ...}``; the episode restarts and
  the reply is the new world JSON plus ``first_frame_index`` (the index of the new
  episode's first frame: frames before it belong to the old one) and ``t_s``.

Requests are validated in Zenoh's thread; the arm is only touched on the agent's loop
thread (:class:`~manipulation.agent_link.LoopTasks`).
"""

from __future__ import annotations

import dataclasses
import logging
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np

from i2s_flight.frames import make_transform, quat_to_matrix
from i2s_flight.link import keys
from i2s_flight.link.codec import PayloadError, decode_pose, encode_frame, encode_json
from i2s_flight.types import Frame
from manipulation.agent_link import parse_reset, serve_query
from manipulation.arm import Arm

if TYPE_CHECKING:
    from manipulation.agent import ArmAgent

log = logging.getLogger("manipulation.agent")

RENDER_PARENT, RENDER_CHILD = "base", "cam_wrist"


@runtime_checkable
class SimulatedArm(Arm, Protocol):
    """What a simulated arm adds: episodes, privileged renders and a judge."""

    def reset(self, task: str, seed: int) -> dict[str, Any]: ...

    def world_info(self) -> dict[str, Any]: ...

    def render_at(self, T_base_cam: np.ndarray, camera: str = "wrist") -> Frame: ...

    def judge(self) -> dict[str, Any]: ...


def declare_sim_queryables(agent: ArmAgent, sim: SimulatedArm, render: bool = True) -> list[Any]:
    """The queryables above; ``render=False`` leaves out the renders at other poses."""
    session, robot, tasks = agent.session, agent.robot, agent.tasks
    timeout_s = agent.query_timeout_s

    def render_at(payload: bytes) -> bytes:
        pose = decode_pose(payload)
        if (pose.parent, pose.child) != (RENDER_PARENT, RENDER_CHILD):
            raise PayloadError(
                f"render request: pose must be parent {RENDER_PARENT!r}, child "
                f"{RENDER_CHILD!r}, got {pose.parent!r} -> {pose.child!r}"
            )
        T_base_cam = make_transform(quat_to_matrix(pose.q_wxyz), pose.p_m)
        frame = tasks.call(lambda: sim.render_at(T_base_cam, camera="wrist"), timeout_s)
        return encode_frame(dataclasses.replace(frame, stamp_s=agent.t_s))

    def world(payload: bytes) -> bytes:
        return encode_json(tasks.call(sim.world_info, timeout_s))

    def reset(payload: bytes) -> bytes:
        task, seed = parse_reset(payload)

        def do_reset() -> dict[str, Any]:
            reply = agent.new_episode(sim.reset(task, seed))
            log.info(
                "reset: task %s seed %d, first frame %d", task, seed, reply["first_frame_index"]
            )
            return reply

        return encode_json(tasks.call(do_reset, timeout_s))

    rejects = agent.rejects
    parts = []
    if render:
        parts.append(
            session.declare_queryable(
                keys.render(robot, "wrist"),
                serve_query("render", render_at, rejects),
                complete=True,
            )
        )
    return [
        *parts,
        session.declare_queryable(
            keys.world_info(robot), serve_query("world", world, rejects), complete=True
        ),
        session.declare_queryable(
            keys.reset(robot), serve_query("reset", reset, rejects), complete=True
        ),
    ]
