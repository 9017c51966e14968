"""Input checks shared by the flow backends (and reused by ``servo``).

Every check raises ``ValueError`` naming the argument, the value seen and what was expected.
"""

from __future__ import annotations

import cv2
import numpy as np

from i2s_flight.types import FlowField


def check_rgb(name: str, rgb: object, min_side: int = 1) -> np.ndarray:
    """``rgb`` must be a non-empty HxWx3 uint8 array with both sides >= ``min_side``."""
    if not isinstance(rgb, np.ndarray):
        raise ValueError(f"{name}: expected an HxWx3 uint8 numpy array, got {type(rgb).__name__}")
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise ValueError(f"{name}: expected shape HxWx3, got {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise ValueError(f"{name}: expected dtype uint8, got {rgb.dtype}")
    if rgb.shape[0] == 0 or rgb.shape[1] == 0:
        raise ValueError(f"{name}: empty image of shape {rgb.shape}")
    if min(rgb.shape[0], rgb.shape[1]) < min_side:
        raise ValueError(
            f"{name}: image {rgb.shape[1]}x{rgb.shape[0]} is too small, both sides must be >= {min_side}"
        )
    return rgb


def check_image_pair(
    a_rgb: object, b_rgb: object, min_side: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Both images valid (see :func:`check_rgb`) and of the same size."""
    a = check_rgb("a_rgb", a_rgb, min_side)
    b = check_rgb("b_rgb", b_rgb, min_side)
    if a.shape != b.shape:
        raise ValueError(f"a_rgb and b_rgb must have the same size, got {a.shape} and {b.shape}")
    return a, b


def check_flow(name: str, flow: FlowField, height: int, width: int) -> FlowField:
    """A dense flow of the given size with finite values only."""
    if not isinstance(flow, FlowField):
        raise ValueError(f"{name}: expected a FlowField, got {type(flow).__name__}")
    if flow.uv_px.shape[:2] != (height, width):
        raise ValueError(
            f"{name}: flow is {flow.uv_px.shape[1]}x{flow.uv_px.shape[0]} but the image is "
            f"{width}x{height}"
        )
    if not np.all(np.isfinite(flow.uv_px)):
        bad = int(np.count_nonzero(~np.isfinite(flow.uv_px)))
        raise ValueError(f"{name}: flow holds {bad} non-finite (NaN/inf) values")
    return flow


def to_gray(rgb: np.ndarray) -> np.ndarray:
    """RGB uint8 -> grey uint8 (ITU-R BT.601 weights, as OpenCV)."""
    return cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
