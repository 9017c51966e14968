"""OpenCV DIS optical flow (the default backend): fast, CPU, deterministic."""

from __future__ import annotations

import cv2
import numpy as np

from i2s_flight.flow.base import FLOW_ESTIMATORS
from i2s_flight.flow.checks import check_image_pair, to_gray
from i2s_flight.types import FlowField

DIS_PRESETS: dict[str, int] = {
    "ultrafast": cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST,
    "fast": cv2.DISOPTICAL_FLOW_PRESET_FAST,
    "medium": cv2.DISOPTICAL_FLOW_PRESET_MEDIUM,
}
# OpenCV's DIS refuses images whose larger side is under 12 px; ask for 16 on both sides.
DIS_MIN_SIDE_PX = 16


class DISFlow:
    """Dense inverse search flow (Kroeger et al. 2016) from ``a`` to ``b``.

    ``preset`` is one of ``ultrafast``, ``fast``, ``medium`` (256x256 here: about 0.6, 1.5,
    4.8 ms). The flow is in pixels, ``uv_px[y, x]`` = where pixel (x, y) of ``a`` went in ``b``.
    """

    def __init__(self, preset: str = "medium") -> None:
        if preset not in DIS_PRESETS:
            raise ValueError(
                f"DISFlow.preset: expected one of {sorted(DIS_PRESETS)}, got {preset!r}"
            )
        self.preset = preset
        self.name = f"dis-{preset}"
        self._dis = cv2.DISOpticalFlow_create(DIS_PRESETS[preset])  # type: ignore[attr-defined]

    def __call__(self, a_rgb: np.ndarray, b_rgb: np.ndarray) -> FlowField:
        a, b = check_image_pair(a_rgb, b_rgb, min_side=DIS_MIN_SIDE_PX)
        uv = self._dis.calc(to_gray(a), to_gray(b), None)
        return FlowField(uv_px=uv, method=self.name)


FLOW_ESTIMATORS.register("dis")(DISFlow)
