"""Dense optical flow backends, chosen by name.

Importing this package registers ``dis`` (default), ``farneback`` and ``raft`` (whose torch
and torchvision load only when a RAFT estimator is built).
"""

from __future__ import annotations

from i2s_flight.flow import dis, farneback, raft  # noqa: F401  (register the backends)
from i2s_flight.flow.base import FLOW_ESTIMATORS, FlowEstimator
from i2s_flight.flow.dis import DIS_PRESETS, DISFlow
from i2s_flight.flow.farneback import FarnebackFlow
from i2s_flight.flow.raft import RAFTFlow

DEFAULT_FLOW = "dis"


def make_flow(name: str = DEFAULT_FLOW, **kwargs: object) -> FlowEstimator:
    """Build a registered flow estimator, e.g. ``make_flow("dis", preset="fast")``."""
    return FLOW_ESTIMATORS.create(name, **kwargs)


__all__ = [
    "DEFAULT_FLOW",
    "DIS_PRESETS",
    "FLOW_ESTIMATORS",
    "DISFlow",
    "FarnebackFlow",
    "FlowEstimator",
    "RAFTFlow",
    "make_flow",
]
