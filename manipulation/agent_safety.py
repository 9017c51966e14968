"""The arm agent's own safety layer (pure functions): what the agent lets through to the arm.

The core has its own governor; this one sits next to the arm and trusts nothing that came
over the network. One call of :func:`govern_twist` per agent tick, in this order:

1. No command, or a command too old: stop. A command is in force for at most
   ``command_timeout_s`` after it arrived, on the wall clock *and* on the agent's clock
   (lockstep time); a tick only applies it if it is still fresh at the end of the tick,
   so the arm never moves on a command older than the timeout.
2. Not finite: stop.
3. Speed: linear and angular parts scaled down uniformly (one factor for all six
   components, so the direction of motion is kept) to ``max_linear_m_s`` /
   ``max_angular_rad_s``.
4. Workspace: the wrist camera's position in the base frame stays in an axis-aligned box.
   Motion that would leave the box within the tick is stopped along the outward
   components (base axes) only; motion along the box's walls and back inside is kept.

It returns the camera twist actually applied and the reasons it differs from the request.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from i2s_flight.frames import invert_transform, velocity_twist_matrix

# Reasons, as they appear in the state JSON's ``safety`` list.
NO_COMMAND = "no_command"
TIMEOUT = "timeout"
NOT_FINITE = "not_finite"
LINEAR_LIMIT = "linear_limit"
ANGULAR_LIMIT = "angular_limit"
_AXES = "xyz"


@dataclass(frozen=True)
class AgentLimits:
    """Limits for an xArm on a table (base frame: z up, x forward, metres).

    The default box keeps the wrist camera in front of the base, above the table top and
    within the arm's comfortable reach (xArm6: 0.7 m).
    """

    max_linear_m_s: float = 0.15
    max_angular_rad_s: float = 0.5
    workspace_min_m: tuple[float, float, float] = (0.10, -0.50, 0.05)
    workspace_max_m: tuple[float, float, float] = (0.75, 0.50, 0.80)
    command_timeout_s: float = 0.3

    def __post_init__(self) -> None:
        for name in ("max_linear_m_s", "max_angular_rad_s", "command_timeout_s"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"AgentLimits.{name}: expected a finite number > 0, got {value!r}")
        lo = _triple("AgentLimits.workspace_min_m", self.workspace_min_m)
        hi = _triple("AgentLimits.workspace_max_m", self.workspace_max_m)
        for i, axis in enumerate(_AXES):
            if not lo[i] < hi[i]:
                raise ValueError(
                    f"AgentLimits.workspace: {axis} min {lo[i]} must be below max {hi[i]}"
                )
        object.__setattr__(self, "workspace_min_m", lo)
        object.__setattr__(self, "workspace_max_m", hi)

    def contains(self, p_base_m: np.ndarray, tol_m: float = 0.0) -> bool:
        p = np.asarray(p_base_m, dtype=np.float64).reshape(3)
        lo, hi = np.array(self.workspace_min_m), np.array(self.workspace_max_m)
        return bool(np.all(p >= lo - tol_m) and np.all(p <= hi + tol_m))


def _triple(field: str, values: Sequence[float]) -> tuple[float, float, float]:
    try:
        a = [float(v) for v in values]
    except (TypeError, ValueError):
        raise ValueError(f"{field}: expected 3 numbers, got {values!r}") from None
    if len(a) != 3 or not all(math.isfinite(v) for v in a):
        raise ValueError(f"{field}: expected 3 finite numbers, got {values!r}")
    return (a[0], a[1], a[2])


@dataclass(frozen=True)
class GovernedTwist:
    """The wrist-camera twist actually applied (cam_wrist frame, m/s and rad/s) and why it
    differs from the one requested (empty when it went through unchanged)."""

    v_cam: np.ndarray
    reasons: tuple[str, ...]

    @property
    def stopped(self) -> bool:
        return not bool(np.any(self.v_cam))


def _stop(reason: str) -> GovernedTwist:
    return GovernedTwist(np.zeros(6), (reason,))


def command_is_stale(age_wall_s: float, age_clock_s: float, dt_s: float, timeout_s: float) -> bool:
    """True when a command that arrived ``age_*`` ago would be older than ``timeout_s`` by
    the end of a tick of ``dt_s`` (wall clock or agent clock, whichever is older)."""
    oldest = max(age_wall_s, age_clock_s)
    return not oldest + dt_s <= timeout_s  # NaN ages count as stale


def limit_speed(v_cam: np.ndarray, limits: AgentLimits) -> tuple[np.ndarray, tuple[str, ...]]:
    """Scale the whole twist by one factor so both norms are within their limits."""
    v = np.asarray(v_cam, dtype=np.float64).reshape(6)
    lin, ang = float(np.linalg.norm(v[:3])), float(np.linalg.norm(v[3:]))
    scale, reasons = 1.0, []
    if lin > limits.max_linear_m_s:
        scale = limits.max_linear_m_s / lin
        reasons.append(LINEAR_LIMIT)
    if ang > limits.max_angular_rad_s:
        scale = min(scale, limits.max_angular_rad_s / ang)
        reasons.append(ANGULAR_LIMIT)
    return v * scale, tuple(reasons)


def hold_workspace(
    v_cam: np.ndarray, T_base_cam: np.ndarray, dt_s: float, limits: AgentLimits
) -> tuple[np.ndarray, tuple[str, ...]]:
    """Stop the outward base-frame components of the camera's linear velocity that would
    carry it out of the box within ``dt_s`` (it may still reach the wall exactly)."""
    v = np.asarray(v_cam, dtype=np.float64).reshape(6).copy()
    R_base_cam = np.asarray(T_base_cam, dtype=np.float64)[:3, :3]
    p = np.asarray(T_base_cam, dtype=np.float64)[:3, 3]
    v_base = R_base_cam @ v[:3]
    reasons = []
    for i, axis in enumerate(_AXES):
        lo, hi = limits.workspace_min_m[i], limits.workspace_max_m[i]
        if v_base[i] > 0 and p[i] + v_base[i] * dt_s > hi:
            v_base[i] = max(0.0, (hi - p[i]) / dt_s)
            reasons.append(f"workspace_{axis}_max")
        elif v_base[i] < 0 and p[i] + v_base[i] * dt_s < lo:
            v_base[i] = min(0.0, (lo - p[i]) / dt_s)
            reasons.append(f"workspace_{axis}_min")
    if reasons:
        v[:3] = R_base_cam.T @ v_base
    return v, tuple(reasons)


def govern_twist(
    v_cam: np.ndarray | None,
    *,
    age_wall_s: float,
    age_clock_s: float,
    dt_s: float,
    T_base_cam: np.ndarray,
    limits: AgentLimits,
) -> GovernedTwist:
    """The twist to apply this tick (see the module docstring for the order of checks).

    ``v_cam``: the latest valid command as a camera twist, or None if none ever came;
    ``age_*``: how long ago it arrived; ``T_base_cam``: the wrist camera now.
    """
    if v_cam is None:
        return _stop(NO_COMMAND)
    if command_is_stale(age_wall_s, age_clock_s, dt_s, limits.command_timeout_s):
        return _stop(TIMEOUT)
    v = np.asarray(v_cam, dtype=np.float64).reshape(6)
    if not np.all(np.isfinite(v)):
        return _stop(NOT_FINITE)
    v, speed_reasons = limit_speed(v, limits)
    v, box_reasons = hold_workspace(v, T_base_cam, dt_s, limits)
    return GovernedTwist(v, speed_reasons + box_reasons)


def camera_twist(
    frame: str, v6: np.ndarray, T_tool_cam: np.ndarray, T_base_cam: np.ndarray
) -> np.ndarray:
    """A commanded twist in ``frame`` as the wrist-camera twist the Arm takes.

    - ``camera``: as is.
    - ``tool``: the tool's twist (at the tool origin, tool axes), moved to the camera
      through the rigid mount: ``V_cam_tool @ v_tool``.
    - ``base``: the camera's own twist (at the camera origin) written in base axes,
      rotated into camera axes.
    """
    v = np.asarray(v6, dtype=np.float64).reshape(6)
    if frame == "camera":
        return v
    if frame == "tool":
        return velocity_twist_matrix(invert_transform(np.asarray(T_tool_cam))) @ v
    if frame == "base":
        R_cam_base = np.asarray(T_base_cam, dtype=np.float64)[:3, :3].T
        return np.concatenate([R_cam_base @ v[:3], R_cam_base @ v[3:]])
    raise ValueError(f"twist frame: expected camera, tool or base, got {frame!r}")
