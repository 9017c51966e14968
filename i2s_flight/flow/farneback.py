"""OpenCV Farneback dense optical flow (a slower classical reference)."""

from __future__ import annotations

import cv2
import numpy as np

from i2s_flight.flow.base import FLOW_ESTIMATORS
from i2s_flight.flow.checks import check_image_pair, to_gray
from i2s_flight.types import FlowField


class FarnebackFlow:
    """Polynomial-expansion flow (Farneback 2003) from ``a`` to ``b``, in pixels.

    Parameters are OpenCV's; the defaults are the common ones from OpenCV's samples.
    """

    name = "farneback"

    def __init__(
        self,
        pyr_scale: float = 0.5,
        levels: int = 3,
        winsize: int = 15,
        iterations: int = 3,
        poly_n: int = 5,
        poly_sigma: float = 1.2,
    ) -> None:
        if not 0.0 < pyr_scale < 1.0:
            raise ValueError(f"FarnebackFlow.pyr_scale: expected in (0, 1), got {pyr_scale}")
        if levels < 1 or winsize < 3 or iterations < 1:
            raise ValueError(
                f"FarnebackFlow: levels >= 1, winsize >= 3, iterations >= 1 expected, got "
                f"levels={levels}, winsize={winsize}, iterations={iterations}"
            )
        if poly_n not in (5, 7):
            raise ValueError(f"FarnebackFlow.poly_n: expected 5 or 7, got {poly_n}")
        self.params = (pyr_scale, levels, winsize, iterations, poly_n, poly_sigma)

    def __call__(self, a_rgb: np.ndarray, b_rgb: np.ndarray) -> FlowField:
        a, b = check_image_pair(a_rgb, b_rgb, min_side=8)
        pyr_scale, levels, winsize, iterations, poly_n, poly_sigma = self.params
        uv = cv2.calcOpticalFlowFarneback(
            to_gray(a),
            to_gray(b),
            None,
            pyr_scale,
            levels,
            winsize,
            iterations,
            poly_n,
            poly_sigma,
            0,
        )
        return FlowField(uv_px=uv, method=self.name)


FLOW_ESTIMATORS.register("farneback")(FarnebackFlow)
