"""The ``replay`` camera: recorded folders and video files, paced or on demand."""

from __future__ import annotations

import asyncio
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from i2s_flight.camera import CAMERAS, CameraEnded, CameraError
from i2s_flight.camera.replay import ReplayCamera, write_recording
from i2s_flight.frames import euler_to_matrix, matrix_to_quat
from i2s_flight.types import Frame, Intrinsics, Pose
from tests.camera._contract import check_camera

K = Intrinsics(fx=40.0, fy=41.0, cx=19.5, cy=14.5, width=40, height=30)


def _frames(n: int = 5, seed: int = 0) -> list[Frame]:
    rng = np.random.default_rng(seed)
    return [
        Frame(
            rgb=rng.integers(0, 256, (30, 40, 3), dtype=np.uint8),
            stamp_s=10.0 + 0.1 * k,
            intrinsics=K,
            index=k,
            pose_true=Pose(
                np.array([0.2 * k, 0.0, -1.0]), matrix_to_quat(euler_to_matrix(0, 0, 0.1 * k))
            ),
        )
        for k in range(n)
    ]


def _replay(path: Path, **kw) -> ReplayCamera:
    cam = CAMERAS.create("replay", path=path, **kw)
    assert isinstance(cam, ReplayCamera)
    return cam


async def test_contract(tmp_path: Path) -> None:
    await check_camera(_replay(write_recording(tmp_path / "rec", _frames(6)), rate_hz=100.0))


async def test_a_folder_replays_bit_exact_with_its_K_stamps_and_poses(tmp_path: Path) -> None:
    recorded = _frames(5)
    folder = write_recording(tmp_path / "rec", recorded)
    async with _replay(folder, realtime=False) as cam:
        got = [f async for f in cam.frames(timeout_s=2.0)]
        stats = cam.stats()
    assert len(got) == 5 and stats.dropped == 0  # on demand: nothing is dropped
    for a, b in zip(recorded, got, strict=True):
        np.testing.assert_array_equal(a.rgb, b.rgb)
        assert b.intrinsics == K and b.stamp_s == a.stamp_s and b.index == a.index
        assert b.pose_true is not None and a.pose_true is not None
        np.testing.assert_allclose(b.pose_true.p_m, a.pose_true.p_m)
        np.testing.assert_allclose(b.pose_true.q_wxyz, a.pose_true.q_wxyz)


async def test_paced_at_the_rate_asked_and_stamped_by_it(tmp_path: Path) -> None:
    folder = write_recording(tmp_path / "rec", _frames(6))
    (folder / "stamps.txt").unlink()
    async with _replay(folder, rate_hz=25.0) as cam:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        got = [f async for f in cam.frames(timeout_s=1.0)]
        took = loop.time() - t0
    assert [f.index for f in got] == list(range(6))  # a fast consumer sees every frame
    np.testing.assert_allclose([f.stamp_s for f in got], np.arange(6) / 25.0)
    assert 5 / 25.0 * 0.9 <= took < 1.0  # six frames at 25 Hz: five periods


async def test_plays_the_recorded_stamps_pace_and_loops_with_rising_stamps(tmp_path: Path) -> None:
    folder = write_recording(tmp_path / "rec", _frames(3))  # stamps 0.1 s apart
    async with _replay(folder, loop=True) as cam:
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        got = []
        async for f in cam.frames(timeout_s=1.0):
            got.append(f)
            if len(got) == 7:
                break
        took = loop.time() - t0
    stamps = np.array([f.stamp_s for f in got])
    np.testing.assert_allclose(np.diff(stamps), 0.1, atol=1e-9)
    np.testing.assert_array_equal(got[3].rgb, got[0].rgb)
    assert 0.55 <= took < 1.5


async def test_the_end_of_a_recording_is_reported(tmp_path: Path) -> None:
    folder = write_recording(tmp_path / "rec", _frames(2))
    async with _replay(folder, realtime=False) as cam:
        assert len([f async for f in cam.frames(timeout_s=1.0)]) == 2
        await asyncio.sleep(0.55)  # the last frame goes stale
        with pytest.raises(CameraEnded):
            await cam.latest(timeout_s=0.5)


async def test_intrinsics_from_the_options_when_the_folder_has_none(tmp_path: Path) -> None:
    folder = write_recording(tmp_path / "rec", _frames(2))
    (folder / "intrinsics.json").unlink()
    with pytest.raises(CameraError, match="intrinsics .* or vfov_deg"):
        await _replay(folder).start()
    async with _replay(folder, vfov_deg=60.0, width=80, height=60, realtime=False) as cam:
        f = await cam.latest(timeout_s=2.0)
    assert f.intrinsics == Intrinsics.from_fov(80, 60, 60.0) and f.rgb.shape == (60, 80, 3)


async def test_bad_recordings_are_refused_with_the_reason(tmp_path: Path) -> None:
    with pytest.raises(CameraError, match="no such folder"):
        await _replay(tmp_path / "nothing").start()
    (tmp_path / "empty").mkdir()
    with pytest.raises(CameraError, match="no .png"):
        await _replay(tmp_path / "empty").start()
    folder = write_recording(tmp_path / "rec", _frames(3))
    (folder / "stamps.txt").write_text("0.0\n0.1\n")
    with pytest.raises(CameraError, match="2 stamps for 3 images"):
        await _replay(folder).start()
    (folder / "stamps.txt").write_text("0.0\n0.2\n0.1\n")
    with pytest.raises(CameraError, match="increasing"):
        await _replay(folder).start()
    (folder / "stamps.txt").unlink()
    (folder / "intrinsics.json").write_text(json.dumps({"fx": 1.0}))
    with pytest.raises(CameraError, match="lacks fy, cx, cy, width, height"):
        await _replay(folder).start()


async def test_a_video_file_replays(tmp_path: Path) -> None:
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 25.0, (64, 48))
    assert writer.isOpened()
    colours = [(0, 0, 255), (0, 255, 0), (255, 0, 0), (0, 0, 255)]  # BGR: red, green, blue
    for bgr in colours:
        writer.write(np.full((48, 64, 3), bgr, dtype=np.uint8))
    writer.release()
    async with _replay(path, vfov_deg=60.0, realtime=False) as cam:
        got = [f async for f in cam.frames(timeout_s=2.0)]
    assert len(got) == 4
    dominant = [int(np.argmax(f.rgb.reshape(-1, 3).mean(0))) for f in got]
    assert dominant == [0, 1, 2, 0]  # RGB order: red, green, blue, red
    np.testing.assert_allclose([f.stamp_s for f in got], np.arange(4) / 25.0)
    assert got[0].intrinsics == Intrinsics.from_fov(64, 48, 60.0)
