"""The ``opencv`` camera: source classification, a real video file through cv2.VideoCapture,
and the errors for devices that are not there."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from i2s_flight.camera import CAMERAS, CameraError
from i2s_flight.camera.opencv import OpenCVCamera, describe_source
from i2s_flight.types import Intrinsics
from tests.camera._contract import check_camera


def _clip(path: Path, n: int = 8, fps: float = 50.0, size: tuple[int, int] = (160, 120)) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), fps, size)
    assert writer.isOpened()
    for k in range(n):
        img = np.zeros((size[1], size[0], 3), np.uint8)
        img[:, :, 2] = 220  # BGR: a red image ...
        cv2.rectangle(img, (10 + 5 * k, 20), (50 + 5 * k, 60), (255, 0, 0), -1)  # ... a blue box
        writer.write(img)
    writer.release()
    return path


def _opencv(source, **kw) -> OpenCVCamera:
    cam = CAMERAS.create("opencv", source=source, **kw)
    assert isinstance(cam, OpenCVCamera)
    return cam


@pytest.mark.parametrize(
    ("source", "kind"),
    [
        (0, "v4l2"),
        ("2", "v4l2"),
        ("/dev/video1", "v4l2"),
        (
            "v4l2src device=/dev/video0 ! videoconvert ! video/x-raw,format=BGR ! appsink",
            "gstreamer",
        ),
        ("rtsp://192.168.1.10:8554/cam", "stream"),
        ("http://drone.local:8080/stream.mjpg", "stream"),
        ("flight.mp4", "file"),
    ],
)
def test_sources_are_told_apart(source, kind) -> None:
    assert describe_source(source).kind == kind


def test_bad_sources_and_missing_optics_are_refused() -> None:
    bad_sources: list[Any] = [-1, "", True, 1.5]
    for bad in bad_sources:
        with pytest.raises(CameraError, match="source"):
            OpenCVCamera(bad, vfov_deg=60.0)
    with pytest.raises(CameraError, match="needs intrinsics .* or vfov_deg"):
        OpenCVCamera(0)
    with pytest.raises(CameraError, match="not both"):
        OpenCVCamera(0, vfov_deg=60.0, intrinsics=Intrinsics.from_fov(64, 48, 60.0))


async def test_contract_on_a_video_file(tmp_path: Path) -> None:
    await check_camera(_opencv(str(_clip(tmp_path / "c.avi")), vfov_deg=70.0))


async def test_a_video_file_gives_rgb_frames_with_the_calibration_scaled(tmp_path: Path) -> None:
    clip = _clip(tmp_path / "c.avi", n=6, fps=50.0)
    calib = Intrinsics(fx=150.0, fy=152.0, cx=79.0, cy=60.0, width=160, height=120)
    async with _opencv(str(clip), intrinsics=calib, width=80, height=60) as cam:
        got = [f async for f in cam.frames(timeout_s=2.0)]
    assert len(got) == 6
    f = got[0]
    assert f.rgb.shape == (60, 80, 3) and f.intrinsics == calib.scaled(80, 60)
    assert f.intrinsics.fx == pytest.approx(75.0)
    corner = f.rgb[2, 70].astype(int)  # background: red in RGB order
    box = f.rgb[20, 15].astype(int)  # the box: blue
    assert corner[0] > 180 and corner[2] < 60
    assert box[2] > 180 and box[0] < 60
    # File frames carry their position in the file, 1/50 s apart.
    np.testing.assert_allclose(np.diff([g.stamp_s for g in got]), 0.02, atol=1e-3)
    assert [g.index for g in got] == list(range(6))


async def test_a_missing_file_or_device_names_the_source(tmp_path: Path) -> None:
    with pytest.raises(CameraError, match="no such video file"):
        await _opencv(str(tmp_path / "none.mp4"), vfov_deg=60.0).start()
    with pytest.raises(CameraError, match="/dev/video57.*did not open"):
        await _opencv("/dev/video57", vfov_deg=60.0, open_timeout_s=1.0).start()


async def test_a_gstreamer_pipeline_without_gstreamer_says_so() -> None:
    if cv2.videoio_registry.hasBackend(cv2.CAP_GSTREAMER):
        pytest.skip("this OpenCV build has GStreamer")
    cam = _opencv("videotestsrc ! videoconvert ! appsink", vfov_deg=60.0)
    with pytest.raises(CameraError, match="no GStreamer backend"):
        await cam.start()
