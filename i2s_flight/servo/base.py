"""The Controller protocol: images (or target flow) in, twist out."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from i2s_flight.registry import Registry
from i2s_flight.types import FlowField, Frame, Twist


@dataclass(frozen=True)
class ServoObservation:
    """What a controller sees at one step.

    ``goal_rgb`` is the (sub)goal image; ``previous`` the last frame (flow-depth proxy);
    ``flow_to_goal`` may carry a precomputed flow current -> goal.
    """

    current: Frame
    goal_rgb: np.ndarray
    previous: Frame | None = None
    flow_to_goal: FlowField | None = None


@dataclass(frozen=True)
class ServoOutput:
    twist: Twist  # frame "camera" (6 DoF) or "body_frd" (4 DoF: w_rad_s = (0, 0, yaw_rate))
    photometric_error: float
    timings_s: dict[str, float] = field(default_factory=dict)
    info: dict[str, float] = field(default_factory=dict)


@runtime_checkable
class Controller(Protocol):
    name: str

    def reset(self, seed: int | None = None) -> None: ...

    def step(self, obs: ServoObservation) -> ServoOutput: ...


CONTROLLERS: Registry[Controller] = Registry("controller")
