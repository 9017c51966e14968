"""``final-image``: one fixed goal image, whatever the view (the paper's RTVS baseline,
"given the true final image").

Every ``imagine()`` returns the same image, so two successive subgoals never differ and
Algorithm 1 ends after one servo run: plain RTVS towards the final view.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from i2s_flight.foresight.base import (
    FORESIGHTS,
    ForesightError,
    Observation,
    Subgoal,
    check_subgoal,
)


def load_rgb(path: str | Path) -> np.ndarray:
    """An image file as HxWx3 uint8 RGB; :class:`ForesightError` if it cannot be read."""
    p = Path(path)
    if not p.is_file():
        raise ForesightError(f"final-image: no such image file {str(p)!r}")
    bgr = cv2.imread(str(p), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ForesightError(f"final-image: OpenCV cannot decode {str(p)!r} as an image")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


@FORESIGHTS.register("final-image")
class FinalImageForesight:
    """Returns ``image`` (an HxWx3 uint8 RGB array, or the path of an image file) as every
    subgoal. It must be the camera's size; the error says both sizes if it is not."""

    name = "final-image"
    privileged = False

    def __init__(self, image: np.ndarray | str | Path) -> None:
        if isinstance(image, (str, Path)):
            rgb = load_rgb(image)
            self.origin = str(image)
        else:
            rgb = np.asarray(image)
            self.origin = "array"
            if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
                raise ForesightError(
                    f"final-image: expected an HxWx3 uint8 RGB image, got shape {rgb.shape} "
                    f"dtype {rgb.dtype}"
                )
        rgb = np.array(rgb, dtype=np.uint8, copy=True)
        rgb.flags.writeable = False  # shared by every subgoal: nobody may edit it
        self.rgb = rgb
        self.calls = 0

    def reset(self) -> None:
        self.calls = 0

    async def imagine(self, observation: Observation, prompt: str) -> Subgoal:
        self.calls += 1
        subgoal = Subgoal(
            rgb=self.rgb,
            stamp_s=observation.frame.stamp_s,
            source=self.name,
            info={"origin": self.origin, "call": self.calls},
        )
        return check_subgoal(self.name, subgoal, observation)

    async def close(self) -> None:
        pass
