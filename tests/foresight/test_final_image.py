"""The foresight protocol's core pieces and the ``final-image`` backend (no simulator)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from i2s_flight.foresight import (
    FORESIGHTS,
    FinalImageForesight,
    Foresight,
    ForesightError,
    Observation,
    Subgoal,
    imagine_checked,
    subgoal_difference,
)
from i2s_flight.types import Frame, Intrinsics


def _frame(rgb: np.ndarray, stamp_s: float = 3.25) -> Frame:
    h, w = rgb.shape[:2]
    return Frame(rgb=rgb, stamp_s=stamp_s, intrinsics=Intrinsics.from_fov(w, h, 60.0))


def _image(seed: int, size: tuple[int, int] = (32, 24)) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)


def test_the_protocol_modules_import_no_zenoh_simulator_or_torch() -> None:
    code = (
        "import sys, i2s_flight.foresight, i2s_flight.foresight.base, "
        "i2s_flight.foresight.final_image\n"
        "from i2s_flight.foresight import FORESIGHTS\n"
        "assert {'oracle', 'final-image'} <= set(FORESIGHTS.names()), FORESIGHTS.names()\n"
        "bad = {'zenoh', 'sitl', 'pybullet', 'torch', 'diffusers', 'pymavlink', 'mavsdk'}\n"
        "print(','.join(sorted(m for m in sys.modules if m.split('.')[0] in bad)))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "", f"pulled in: {res.stdout.strip()}"


async def test_final_image_returns_its_image_every_time() -> None:
    goal = _image(1)
    fs = FORESIGHTS.create("final-image", image=goal)
    assert isinstance(fs, Foresight) and fs.privileged is False
    a = await fs.imagine(Observation(_frame(_image(2), 3.25)), "cross the door")
    b = await imagine_checked(fs, Observation(_frame(_image(3), 3.5)), "cross the door", 1.0)
    np.testing.assert_array_equal(a.rgb, goal)
    assert a.rgb is b.rgb and subgoal_difference(a, b) == 0.0  # eps_p: arrived at once
    assert (a.source, a.stamp_s, b.stamp_s) == ("final-image", 3.25, 3.5)
    goal[0, 0] = 255 - goal[0, 0]  # the caller's array is copied, not aliased
    assert a.rgb[0, 0, 0] != goal[0, 0, 0]
    with pytest.raises(ValueError):
        a.rgb[0, 0, 0] = 0  # read-only: no consumer can edit the shared goal
    await fs.close()


async def test_final_image_from_a_file(tmp_path: Path) -> None:
    goal = _image(4)
    path = tmp_path / "goal.png"
    assert cv2.imwrite(str(path), cv2.cvtColor(goal, cv2.COLOR_RGB2BGR))
    fs = FinalImageForesight(path)
    sub = await fs.imagine(Observation(_frame(_image(5))), "")
    np.testing.assert_array_equal(sub.rgb, goal)  # PNG is lossless, and RGB order is kept
    assert sub.info["origin"] == str(path)
    with pytest.raises(ForesightError, match="no such image"):
        FinalImageForesight(tmp_path / "missing.png")
    (tmp_path / "bad.png").write_bytes(b"not a png")
    with pytest.raises(ForesightError, match="cannot decode"):
        FinalImageForesight(tmp_path / "bad.png")


async def test_a_goal_of_another_size_is_refused_with_both_sizes() -> None:
    fs = FinalImageForesight(_image(6, (32, 24)))
    with pytest.raises(ForesightError, match="32x24, the observation 40x30"):
        await imagine_checked(fs, Observation(_frame(_image(7, (40, 30)))), "", 1.0)
    with pytest.raises(ForesightError, match="HxWx3 uint8"):
        FinalImageForesight(np.zeros((24, 32), np.uint8))


def test_subgoal_and_difference_check_their_inputs() -> None:
    with pytest.raises(ValueError, match="uint8"):
        Subgoal(rgb=np.zeros((4, 4, 3)), stamp_s=0.0, source="x")
    with pytest.raises(ValueError, match="finite"):
        Subgoal(rgb=np.zeros((4, 4, 3), np.uint8), stamp_s=float("nan"), source="x")
    a, b = np.zeros((2, 2, 3), np.uint8), np.zeros((2, 2, 3), np.uint8)
    b[0, 0] = (10, 0, 0)
    assert subgoal_difference(a, b) == pytest.approx(100 / 4)  # the photometric error
    with pytest.raises(ValueError, match="differ in size"):
        subgoal_difference(a, np.zeros((3, 2, 3), np.uint8))
