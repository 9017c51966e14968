"""Cameras behind one protocol, chosen by name: ``CAMERAS.create(name, **options)``.

Registered: ``zenoh`` (alias ``zenoh_stream``: the SITL shim's stream over Zenoh),
``opencv`` (V4L2 index, GStreamer pipeline, RTSP URL or video file) and ``replay`` (a
recorded folder or a video, for tests). Each backend module is imported when its camera
is first built, so importing this package needs neither Zenoh nor a device.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

from i2s_flight.camera.base import (
    CAMERAS,
    STALE_AFTER_S,
    BufferedCamera,
    Camera,
    CameraEnded,
    CameraError,
    CameraStats,
    CameraTimeout,
    ThreadedCamera,
)


def _lazy(module: str, cls: str) -> Callable[..., Any]:
    def factory(**options: Any) -> Any:
        return getattr(importlib.import_module(module), cls)(**options)

    factory.__doc__ = f"Build {module}.{cls}(**options)."
    return factory


CAMERAS.register("zenoh")(_lazy("i2s_flight.camera.zenoh_stream", "ZenohCamera"))
CAMERAS.register("zenoh_stream")(_lazy("i2s_flight.camera.zenoh_stream", "ZenohCamera"))
CAMERAS.register("opencv")(_lazy("i2s_flight.camera.opencv", "OpenCVCamera"))
CAMERAS.register("replay")(_lazy("i2s_flight.camera.replay", "ReplayCamera"))


def make_camera(name: str, **options: Any) -> Camera:
    """Build a registered camera, e.g. ``make_camera("opencv", source=0, vfov_deg=70)``."""
    return CAMERAS.create(name, **options)


__all__ = [
    "CAMERAS",
    "STALE_AFTER_S",
    "BufferedCamera",
    "Camera",
    "CameraEnded",
    "CameraError",
    "CameraStats",
    "CameraTimeout",
    "ThreadedCamera",
    "make_camera",
]
