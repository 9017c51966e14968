"""The contract every camera backend passes (run through the real registry entry point)."""

from __future__ import annotations

import asyncio

import numpy as np
import pytest

from i2s_flight.camera import Camera, CameraError, CameraTimeout
from i2s_flight.types import Frame


async def check_camera(camera: Camera, *, first_timeout_s: float = 5.0, n: int = 3) -> list[Frame]:
    """Start, read ``n`` frames, check them, close twice. Returns the frames."""
    assert isinstance(camera, Camera)
    with pytest.raises(CameraError, match="start"):
        await camera.latest(timeout_s=0.0)
    assert camera.latest_nowait() is None and camera.is_stale()
    await camera.start()
    await camera.start()  # idempotent
    try:
        first = await camera.latest(timeout_s=first_timeout_s)
        frames = [first]
        async for frame in camera.frames(timeout_s=2.0):
            if frame is first:
                continue
            frames.append(frame)
            camera.done(frame)
            if len(frames) >= n:
                break
        for f in frames:
            K = f.intrinsics
            assert f.rgb.dtype == np.uint8 and f.rgb.shape == (K.height, K.width, 3)
        indices = [f.index for f in frames]
        stamps = [f.stamp_s for f in frames]
        assert indices == sorted(set(indices)), indices  # each frame once, in order
        assert stamps == sorted(set(stamps)), stamps
        assert camera.age_s() < 0.5 and not camera.is_stale()
        stats = camera.stats()
        assert stats.received >= n and stats.delivered >= n
        # A wait of zero on a frame already taken: the current one if fresh, no blocking.
        again = await camera.latest(timeout_s=0.0)
        assert again.index >= frames[-1].index
    finally:
        await camera.close()
    await camera.close()  # idempotent
    with pytest.raises(CameraError, match="closed"):
        await camera.latest(timeout_s=0.1)
    # frames() on a closed camera simply ends.
    assert [f async for f in camera.frames(timeout_s=0.1)] == []
    with pytest.raises(CameraError):
        await camera.start()
    return frames


async def expect_timeout(camera: Camera, timeout_s: float = 0.2) -> str:
    t0 = asyncio.get_running_loop().time()
    with pytest.raises(CameraTimeout) as err:
        await camera.latest(timeout_s=timeout_s)
    took = asyncio.get_running_loop().time() - t0
    assert timeout_s * 0.9 <= took < timeout_s + 0.5
    return str(err.value)
