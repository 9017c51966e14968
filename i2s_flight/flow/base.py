"""The FlowEstimator protocol and its registry."""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from i2s_flight.registry import Registry
from i2s_flight.types import FlowField


@runtime_checkable
class FlowEstimator(Protocol):
    """Dense optical flow from image ``a`` to image ``b`` (both HxWx3 uint8 RGB, same size)."""

    name: str

    def __call__(self, a_rgb: np.ndarray, b_rgb: np.ndarray) -> FlowField: ...


FLOW_ESTIMATORS: Registry[FlowEstimator] = Registry("flow estimator")
