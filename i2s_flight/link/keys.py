"""Key expressions, in one place so publishers and subscribers cannot drift apart."""

from __future__ import annotations

import re

_NAME = re.compile(r"^[A-Za-z0-9_\-]+$")


def _check(kind: str, name: str) -> str:
    if not _NAME.match(name):
        raise ValueError(f"{kind} name {name!r} must match [A-Za-z0-9_-]+")
    return name


def camera(vehicle: str, name: str) -> str:
    return f"i2s/{_check('vehicle', vehicle)}/camera/{_check('camera', name)}"


def render(vehicle: str, name: str) -> str:
    """Queryable: render the camera's view at a requested pose (privileged, sim only)."""
    return f"i2s/{_check('vehicle', vehicle)}/render/{_check('camera', name)}"


def clock(vehicle: str) -> str:
    return f"i2s/{_check('vehicle', vehicle)}/clock"


def lockstep_ack(vehicle: str) -> str:
    return f"i2s/{_check('vehicle', vehicle)}/lockstep/ack"


def judge(vehicle: str) -> str:
    return f"i2s/{_check('vehicle', vehicle)}/judge"


def state_true(vehicle: str) -> str:
    """Privileged ground-truth vehicle state from the simulator."""
    return f"i2s/{_check('vehicle', vehicle)}/state_true"


def world_info(vehicle: str) -> str:
    """Queryable: the simulated world's geometry as JSON (privileged, sim only)."""
    return f"i2s/{_check('vehicle', vehicle)}/world"


def twist_cmd(robot: str) -> str:
    return f"i2s/{_check('robot', robot)}/cmd/twist"


def arm_state(robot: str) -> str:
    """The arm agent's state JSON (joints, tool and wrist-camera poses, safety)."""
    return f"i2s/{_check('robot', robot)}/state"


def gripper_cmd(robot: str) -> str:
    return f"i2s/{_check('robot', robot)}/cmd/gripper"


def robot_all(robot: str) -> str:
    """Every key of one robot (a wildcard: for one subscriber that keeps their order)."""
    return f"i2s/{_check('robot', robot)}/**"


def reset(robot: str) -> str:
    """Queryable: start a new episode (JSON ``{task, seed}`` in, world JSON out; sim only)."""
    return f"i2s/{_check('robot', robot)}/reset"


FORESIGHT_IMAGINE = "i2s/foresight/imagine"
