"""``subgoal_motion``: the camera move a subgoal stands for, read from its ``info``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from i2s_flight.foresight.base import Subgoal, subgoal_motion


def _sub(**info: object) -> Subgoal:
    return Subgoal(np.zeros((4, 4, 3), np.uint8), 0.0, "test", dict(info))


def test_the_move_is_read_in_the_observations_camera_frame() -> None:
    m = subgoal_motion(_sub(t_m=[0.26, 0.0, 0.27], dyaw_deg=7.7))
    assert m is not None
    np.testing.assert_allclose(m.t_cam_m, [0.26, 0.0, 0.27])
    assert m.dyaw_rad == pytest.approx(math.radians(7.7))


@pytest.mark.parametrize(
    "info",
    [
        {},  # InstructPix2Pix, the final image: pixels only
        {"t_m": [0.1, 0.0, 0.2]},  # half a move
        {"t_m": [0.1, float("nan"), 0.2], "dyaw_deg": 1.0},
        {"t_m": [0.1, 0.2], "dyaw_deg": 1.0},
        {"t_m": "left", "dyaw_deg": 1.0},
        {"t_m": [0.1, 0.0, 0.2], "dyaw_deg": float("inf")},
    ],
)
def test_no_or_a_broken_move_reads_as_none(info: dict[str, object]) -> None:
    assert subgoal_motion(_sub(**info)) is None
