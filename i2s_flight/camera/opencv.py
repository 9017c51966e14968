"""``opencv``: a real camera through ``cv2.VideoCapture``, read in a worker thread.

Sources (see :func:`describe_source`):

- ``0`` / ``"0"`` / ``"/dev/video0"``: a V4L2 device (USB, CSI through v4l2);
- a GStreamer pipeline ending in ``appsink`` (needs an OpenCV built with GStreamer; the
  error says so when it is not), e.g.
  ``"nvarguscamerasrc ! video/x-raw(memory:NVMM),width=1280,height=720 ! nvvidconv !
  video/x-raw,format=BGRx ! videoconvert ! video/x-raw,format=BGR ! appsink drop=1"``;
- an ``rtsp://`` / ``http(s)://`` / ``udp://`` / ``rtmp://`` URL (FFmpeg);
- a video file (played at its own frame rate, or ``fps``; ``loop`` to repeat).

Frames are converted BGR -> RGB, resized to the output size, and carry the intrinsics
from the configuration: a calibrated ``intrinsics`` (its width x height is the size it was
calibrated at; it is scaled to the output size) or a vertical field of view ``vfov_deg``.
A live device that stops answering is reopened every ``reopen_after_s``; meanwhile the
camera goes stale and the app holds.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from i2s_flight.camera.base import CameraError, ThreadedCamera
from i2s_flight.types import Frame, Intrinsics

log = logging.getLogger(__name__)

_STREAM_SCHEMES = ("rtsp://", "rtsps://", "http://", "https://", "udp://", "rtmp://", "tcp://")


@dataclass(frozen=True)
class CaptureSource:
    """What a ``source`` means to OpenCV: ``kind`` is v4l2, gstreamer, stream or file."""

    kind: str
    target: int | str
    api: int

    @property
    def live(self) -> bool:
        return self.kind != "file"


def describe_source(source: int | str) -> CaptureSource:
    """Classify a camera source (see the module docstring); ValueError if it is none."""
    if isinstance(source, bool) or not isinstance(source, (int, str)):
        raise ValueError(
            f"opencv camera source: expected a device index, a path, a URL or a GStreamer "
            f"pipeline, got {source!r}"
        )
    v4l2 = cv2.CAP_V4L2 if hasattr(cv2, "CAP_V4L2") else cv2.CAP_ANY
    if isinstance(source, int) or source.strip().isdigit():
        index = int(source)
        if index < 0:
            raise ValueError(f"opencv camera source: device index must be >= 0, got {index}")
        return CaptureSource("v4l2", index, v4l2)
    text = source.strip()
    if not text:
        raise ValueError("opencv camera source: empty string")
    if text.startswith("/dev/video"):
        return CaptureSource("v4l2", text, v4l2)
    if "!" in text:
        return CaptureSource("gstreamer", text, cv2.CAP_GSTREAMER)
    if text.lower().startswith(_STREAM_SCHEMES):
        return CaptureSource("stream", text, cv2.CAP_FFMPEG)
    return CaptureSource("file", text, cv2.CAP_ANY)


def _has_backend(api: int) -> bool:
    try:
        return bool(cv2.videoio_registry.hasBackend(api))
    except Exception:  # very old builds have no registry: let open() decide
        return True


class FrameShaper:
    """Image from a device (BGR, BGRA or grey, any size) -> RGB uint8 at the output size,
    with its intrinsics.

    Output size: ``width`` x ``height`` if given, else the calibrated K's size, else the
    captured size. K: ``intrinsics`` scaled to the output size, else
    ``Intrinsics.from_fov(width, height, vfov_deg)``.
    """

    def __init__(
        self,
        what: str,
        intrinsics: Intrinsics | None = None,
        vfov_deg: float | None = None,
        width: int | None = None,
        height: int | None = None,
    ) -> None:
        if intrinsics is not None and vfov_deg is not None:
            raise CameraError(f"{what}: give intrinsics or vfov_deg, not both")
        if intrinsics is None and vfov_deg is None:
            raise CameraError(
                f"{what}: needs intrinsics (a calibration) or vfov_deg; a camera without K "
                "cannot be servoed on"
            )
        if vfov_deg is not None and not 1.0 <= vfov_deg <= 170.0:
            raise CameraError(f"{what}: vfov_deg must be within 1..170, got {vfov_deg}")
        if (width is None) != (height is None) or (
            width is not None and height is not None and (width <= 0 or height <= 0)
        ):
            raise CameraError(
                f"{what}: give both width and height (> 0) or neither, got {width}x{height}"
            )
        self.what = what
        self.intrinsics = intrinsics
        self.vfov_deg = vfov_deg
        self.size = (width, height) if width is not None and height is not None else None
        self._K_cache: dict[tuple[int, int], Intrinsics] = {}
        self._warned_aspect = False

    def output_size(self, captured_w: int, captured_h: int) -> tuple[int, int]:
        if self.size is not None:
            return self.size
        if self.intrinsics is not None:
            return self.intrinsics.width, self.intrinsics.height
        return captured_w, captured_h

    def intrinsics_for(self, width: int, height: int) -> Intrinsics:
        K = self._K_cache.get((width, height))
        if K is None:
            if self.intrinsics is not None:
                base = self.intrinsics
                K = (
                    base
                    if (base.width, base.height) == (width, height)
                    else base.scaled(width, height)
                )
            else:
                assert self.vfov_deg is not None
                K = Intrinsics.from_fov(width, height, self.vfov_deg)
            self._K_cache[(width, height)] = K
        return K

    def shape(self, image: np.ndarray) -> tuple[np.ndarray, Intrinsics]:
        img = np.asarray(image)
        if img.dtype != np.uint8:
            raise ValueError(f"{self.what}: expected uint8 pixels, got {img.dtype}")
        if img.ndim == 2:
            rgb = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
        elif img.ndim == 3 and img.shape[2] == 3:
            rgb = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        elif img.ndim == 3 and img.shape[2] == 4:
            rgb = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
        else:
            raise ValueError(f"{self.what}: expected a grey, BGR or BGRA image, got {img.shape}")
        h, w = rgb.shape[:2]
        out_w, out_h = self.output_size(w, h)
        if self.intrinsics is not None and not self._warned_aspect:
            cal = self.intrinsics.width / self.intrinsics.height
            if abs((w / h) / cal - 1.0) > 0.01:
                self._warned_aspect = True
                log.warning(
                    "%s: captured %dx%d but the calibration is %dx%d (another aspect ratio): "
                    "K is scaled, check the calibration",
                    self.what,
                    w,
                    h,
                    self.intrinsics.width,
                    self.intrinsics.height,
                )
        if (w, h) != (out_w, out_h):
            interp = cv2.INTER_AREA if out_w < w else cv2.INTER_LINEAR
            rgb = cv2.resize(rgb, (out_w, out_h), interpolation=interp)
        return np.ascontiguousarray(rgb), self.intrinsics_for(out_w, out_h)


class OpenCVCamera(ThreadedCamera):
    """A V4L2 device, GStreamer pipeline, network stream or video file.

    ``capture_width`` / ``capture_height`` / ``fps`` are asked of live devices (they may
    pick something else); ``width`` / ``height`` is the size the app gets. Frames of live
    sources are stamped with ``clock`` at capture; file frames with their position in the
    file. ``realtime`` plays files at ``fps`` (default: the file's rate), else as fast as
    they decode (a slow consumer then misses frames: ``replay`` with ``realtime=False``
    hands out every one); ``loop`` repeats them.
    """

    name = "opencv"

    def __init__(
        self,
        source: int | str = 0,
        *,
        intrinsics: Intrinsics | None = None,
        vfov_deg: float | None = None,
        width: int | None = None,
        height: int | None = None,
        capture_width: int | None = None,
        capture_height: int | None = None,
        fps: float | None = None,
        realtime: bool = True,
        loop: bool = False,
        reopen_after_s: float = 1.0,
        open_timeout_s: float = 10.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(clock=clock)
        try:
            self.source = describe_source(source)
        except ValueError as e:
            raise CameraError(str(e)) from None
        self.name = f"opencv:{self.source.kind}:{self.source.target}"
        self._shaper = FrameShaper(self.name, intrinsics, vfov_deg, width, height)
        if fps is not None and not fps > 0:
            raise CameraError(f"camera {self.name!r}: fps must be > 0, got {fps}")
        self._capture_size = (capture_width, capture_height)
        self._fps = fps
        self._realtime = realtime
        self._loop_file = loop
        self._reopen_after_s = reopen_after_s
        self._open_timeout_s = open_timeout_s
        self._cap: Any = None

    # --- opening ------------------------------------------------------------------------
    def _open_capture(self) -> Any:
        src = self.source
        if src.kind == "gstreamer" and not _has_backend(cv2.CAP_GSTREAMER):
            raise CameraError(
                f"camera {self.name!r}: this OpenCV build has no GStreamer backend "
                "(cv2.getBuildInformation() says 'GStreamer: NO'); use an OpenCV built with "
                "GStreamer, or a V4L2 index / RTSP URL"
            )
        if src.kind == "file" and not Path(str(src.target)).is_file():
            raise CameraError(f"camera {self.name!r}: no such video file {src.target!r}")
        params: list[int] = []
        if src.live:
            ms = int(self._open_timeout_s * 1000)
            params = [cv2.CAP_PROP_OPEN_TIMEOUT_MSEC, ms, cv2.CAP_PROP_READ_TIMEOUT_MSEC, ms]
        cap = cv2.VideoCapture(src.target, src.api, params)
        if not cap.isOpened():
            cap.release()
            raise CameraError(
                f"camera {self.name!r}: cv2.VideoCapture({src.target!r}) did not open "
                f"({src.kind}; backend {src.api}): check the device, URL or pipeline"
            )
        if src.live:
            cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)  # latest frame, not a queue of old ones
            w, h = self._capture_size
            if w:
                cap.set(cv2.CAP_PROP_FRAME_WIDTH, w)
            if h:
                cap.set(cv2.CAP_PROP_FRAME_HEIGHT, h)
            if self._fps:
                cap.set(cv2.CAP_PROP_FPS, self._fps)
        return cap

    def _prepare(self) -> None:
        self._cap = self._open_capture()

    def _release(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None

    # --- reading (worker thread) ----------------------------------------------------------
    def _run(self, stop: threading.Event) -> None:
        file_fps = 0.0
        if not self.source.live:
            file_fps = float(self._cap.get(cv2.CAP_PROP_FPS) or 0.0)
        period_s = 1.0 / (self._fps or file_fps or 30.0)
        pace = not self.source.live and self._realtime
        index = 0
        failures = 0
        next_due = time.monotonic()
        file_offset_s = 0.0  # added to file positions after each loop, so stamps keep rising
        last_stamp_s = 0.0
        while not stop.is_set():
            if self._cap is None:  # reopening a live device
                try:
                    self._cap = self._open_capture()
                    log.info("camera %r: reopened", self.name)
                except CameraError as e:
                    self._record_error("read", str(e))
                    stop.wait(self._reopen_after_s)
                    continue
            ok, image = self._cap.read()
            captured_s = self._clock()
            if not ok or image is None:
                if not self.source.live:
                    if self._loop_file and index > 0:
                        self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                        file_offset_s = last_stamp_s + period_s
                        continue
                    self._end_threadsafe()
                    return
                failures += 1
                self._record_error("read", f"read failed ({failures} in a row)")
                if failures >= 5:
                    self._cap.release()
                    self._cap = None
                    stop.wait(self._reopen_after_s)
                else:
                    stop.wait(0.02)
                continue
            failures = 0
            if self.source.live:
                stamp_s = captured_s
            else:
                stamp_s = file_offset_s + float(self._cap.get(cv2.CAP_PROP_POS_MSEC)) / 1000.0
                last_stamp_s = stamp_s
            try:
                rgb, K = self._shaper.shape(image)
                frame = Frame(rgb=rgb, stamp_s=stamp_s, intrinsics=K, index=index)
            except ValueError as e:
                self._record_error("read", f"frame {index}: {e}")
                continue
            index += 1
            self._push_threadsafe(frame, captured_s)
            if pace:
                next_due += period_s
                delay = next_due - time.monotonic()
                if delay < -period_s:  # far behind: do not race to catch up
                    next_due = time.monotonic()
                elif delay > 0:
                    stop.wait(delay)
