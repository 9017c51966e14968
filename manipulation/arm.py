"""The Arm protocol: what the agent needs from a manipulator backend (PyBullet or xArm).

Frames (right-handed, metres, radians):

- ``base``: the arm's base, z up, x forward (the PyBullet world frame of the simulation).
- ``tool``: the flange/tool centre point (TCP) frame of the backend.
- ``cam_wrist``: the eye-in-hand camera, OpenCV optical convention (x right, y down,
  z along the optical axis), rigidly mounted: ``T_tool_cam``.
- ``cam_overhead``: a fixed camera looking down at the workspace: ``T_base_overhead``.

A backend is driven by a 6-DoF twist of the wrist camera expressed in ``cam_wrist``
(what the visual-servoing core outputs, ``Twist(frame="camera")``). The backend maps it
to joint (sim) or Cartesian tool (real) velocities and enforces its own joint limits;
the agent's safety layer (speed limits, workspace box, command timeout) sits in front.

This module is a protocol only: it imports no PyBullet, SDK, Zenoh or app module.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from i2s_flight.types import Frame

CAMERA_NAMES = ("wrist", "overhead")


class ArmError(RuntimeError):
    """The arm refused or failed a command (the message names the backend and the cause)."""


@dataclass(frozen=True)
class ArmState:
    """A snapshot of the arm. ``T_*`` are 4x4 homogeneous transforms in the base frame."""

    t_s: float  # the backend's clock (sim time, or monotonic wall time on hardware)
    q_rad: np.ndarray  # joint positions, (n,)
    dq_rad_s: np.ndarray  # joint velocities, (n,)
    T_base_tool: np.ndarray
    T_base_cam: np.ndarray  # the wrist camera
    gripper_closed: bool
    in_collision: bool = False
    contacts: tuple[str, ...] = ()  # names of the bodies touched (collision detail)
    limited: tuple[str, ...] = ()  # limits that clipped the last command (joint_limit, ...)
    extra: dict[str, float] = field(default_factory=dict)


@runtime_checkable
class Arm(Protocol):
    """A manipulator backend. All methods are synchronous and called from one thread."""

    name: str  # backend name, e.g. "xarm6-sim", "xarm-real"
    n_joints: int
    T_tool_cam: np.ndarray  # 4x4, the wrist camera on the tool

    def state(self) -> ArmState: ...

    def apply_cam_twist(self, v_cam: np.ndarray, dt_s: float) -> None:
        """Move with the wrist-camera twist ``[vx vy vz wx wy wz]`` (cam_wrist frame, m/s and
        rad/s) for ``dt_s`` seconds (the sim integrates; hardware streams a velocity that
        stays in force for at most ``dt_s`` plus the backend's own timeout)."""
        ...

    def stop(self) -> None:
        """Zero velocity now."""
        ...

    def set_gripper(self, closed: bool) -> None: ...

    def render(self, camera: str) -> Frame:
        """The current view of ``camera`` ("wrist" or "overhead")."""
        ...

    def close(self) -> None: ...
