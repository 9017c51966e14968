"""Large-motion aid for a dense flow: pre-align by the global shift from phase correlation.

DIS (and Farneback) lose track beyond roughly a fifth of the image: in the door world at
128x128, starts 0.3-0.5 m and 10-15 deg away from the goal give 25-37 px rms of flow, and DIS'
median end-point error there equals the flow itself. Most of that motion is a global image
shift (yaw/pitch, lateral moves): :class:`PhaseAlignedFlow` estimates it with
``cv2.phaseCorrelate`` (Hanning window), shifts ``b`` back by it, runs the inner flow on the
aligned pair and adds the shift to the result: median error ~1 px on those starts, unchanged
on small motions (a shift under ``min_shift_px`` or a weak correlation peak is not applied).

This is a :class:`~i2s_flight.flow.base.FlowEstimator` wrapping any other; RTVS uses it for
its target flow (current -> goal). It belongs with the flow backends in the long run.
"""

from __future__ import annotations

import cv2
import numpy as np

from i2s_flight.flow.base import FlowEstimator
from i2s_flight.flow.checks import check_image_pair, to_gray
from i2s_flight.types import FlowField


class PhaseAlignedFlow:
    """``inner(a, shift(b, -s)) + s`` with ``s`` the phase-correlation shift from a to b."""

    def __init__(
        self, inner: FlowEstimator, min_shift_px: float = 1.0, min_response: float = 0.05
    ) -> None:
        if not (np.isfinite(min_shift_px) and min_shift_px >= 0):
            raise ValueError(f"PhaseAlignedFlow.min_shift_px: expected >= 0, got {min_shift_px}")
        if not (np.isfinite(min_response) and 0 <= min_response < 1):
            raise ValueError(
                f"PhaseAlignedFlow.min_response: expected in [0, 1), got {min_response}"
            )
        self.inner = inner
        self.min_shift_px, self.min_response = float(min_shift_px), float(min_response)
        self.name = f"{inner.name}+phase"
        self._windows: dict[tuple[int, int], np.ndarray] = {}
        self.last_shift_px = (0.0, 0.0)
        self.last_response = 0.0

    def global_shift(self, a_rgb: np.ndarray, b_rgb: np.ndarray) -> tuple[float, float, float]:
        """(dx, dy, response): ``b(x) ~ a(x - (dx, dy))``."""
        h, w = a_rgb.shape[:2]
        win = self._windows.get((h, w))
        if win is None:
            win = self._windows[(h, w)] = cv2.createHanningWindow((w, h), cv2.CV_32F)
        ga = to_gray(a_rgb).astype(np.float32)
        gb = to_gray(b_rgb).astype(np.float32)
        (dx, dy), response = cv2.phaseCorrelate(ga, gb, win)
        return float(dx), float(dy), float(response)

    def __call__(self, a_rgb: np.ndarray, b_rgb: np.ndarray) -> FlowField:
        a, b = check_image_pair(a_rgb, b_rgb)
        dx, dy, response = self.global_shift(a, b)
        self.last_response = response
        if response < self.min_response or np.hypot(dx, dy) < self.min_shift_px:
            self.last_shift_px = (0.0, 0.0)
            return self.inner(a, b)
        self.last_shift_px = (dx, dy)
        h, w = a.shape[:2]
        M = np.array([[1.0, 0.0, dx], [0.0, 1.0, dy]])
        b_aligned = cv2.warpAffine(
            b,
            M,
            (w, h),
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=cv2.BORDER_REPLICATE,
        )  # b_aligned(x) = b(x + s) ~ a(x)
        flow = self.inner(a, b_aligned)
        uv = flow.uv_px.astype(np.float32, copy=True)
        uv[..., 0] += dx
        uv[..., 1] += dy
        meta = {
            **flow.meta,
            "prealign_dx_px": dx,
            "prealign_dy_px": dy,
            "prealign_response": response,
        }
        return FlowField(uv_px=uv, method=self.name, meta=meta)
