"""The eye camera's newest frame for the skills, and who acknowledges each frame.

Latest-frame semantics (as the drone's runtime): :meth:`FrameFeed.next` returns the newest
frame above an index, waiting at most a timeout. Inside ``with feed.consume():`` the skill
acknowledges each frame it handled (``done``: a lockstep simulator waits for that); with no
consumer the pump acknowledges every frame itself, so the simulator never waits for nobody.
Frames below ``first_frame_index`` belong to an earlier episode: acknowledged, not shown.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import Awaitable, Callable
from typing import Any

from i2s_flight.camera.base import Camera, CameraError, CameraTimeout
from i2s_flight.types import Frame

log = logging.getLogger(__name__)


class FrameFeed:
    def __init__(
        self, camera: Camera, ack: Callable[[Frame], None], first_frame_index: int = 0
    ) -> None:
        self.camera = camera
        self.done = ack  # acknowledge a handled frame (a no-op outside lockstep)
        self.first_frame_index = first_frame_index
        self.blocked = False  # a camera fault: next() waits for the fault to clear
        self._frame: Frame | None = None
        self._cond = asyncio.Condition()
        self.consumers = 0

    @property
    def latest(self) -> Frame | None:
        return self._frame

    async def _wait(self, ready: Callable[[], bool], timeout_s: float) -> bool:
        async with self._cond:
            try:
                await asyncio.wait_for(self._cond.wait_for(ready), timeout_s)
            except TimeoutError:
                return False
            return True

    async def next(self, after_index: int, timeout_s: float) -> Frame:
        """The newest frame with an index above ``after_index``; CameraTimeout otherwise."""

        def ready() -> bool:
            f = self._frame
            return self.blocked or (f is not None and f.index > after_index)

        if not await self._wait(ready, timeout_s):
            raise CameraTimeout(
                f"no new wrist frame after index {after_index} within {timeout_s:.2f} s"
            )
        if self.blocked:
            raise CameraTimeout(
                f"no new wrist frame after index {after_index}: the camera is stale"
            )
        assert self._frame is not None
        return self._frame

    async def block(self, blocked: bool) -> None:
        """A camera fault (or its end): while blocked, waiters give up with CameraTimeout."""
        if blocked != self.blocked:
            self.blocked = blocked
            async with self._cond:
                self._cond.notify_all()

    async def later(self, count: int, timeout_s: float) -> bool:
        """Wait (at most ``timeout_s``) until ``count`` newer frames have arrived."""
        index = self._frame.index if self._frame is not None else -1

        def ready() -> bool:
            return self._frame is not None and self._frame.index >= index + count

        return await self._wait(ready, timeout_s)

    def consume(self) -> _Consumer:
        """``with feed.consume():`` - frames are acknowledged by the consumer, not the pump."""
        return _Consumer(self)

    async def pump(
        self,
        stopping: Callable[[], bool],
        fault: Callable[[str, str], Any],
        event: Callable[[str], None],
    ) -> None:
        """Hand the camera's frames to the skills until ``stopping()``."""
        await pump_frames(self.camera, self._on_frame, stopping, fault, event)

    async def _on_frame(self, frame: Frame) -> None:
        if frame.index < self.first_frame_index:
            self.done(frame)  # an earlier episode's: only let the sim go on
            return
        async with self._cond:
            self._frame = frame
            self._cond.notify_all()
        if self.consumers == 0:
            self.done(frame)


async def pump_frames(
    camera: Camera,
    on_frame: Callable[[Frame], Awaitable[None]],
    stopping: Callable[[], bool],
    fault: Callable[[str, str], Any],
    event: Callable[[str], None],
) -> None:
    """Every frame of ``camera`` to ``on_frame`` until ``stopping()`` (a flag too: some
    awaits swallow a cancel on Python < 3.12); a camera error is a fault, a timeout is
    the watchdog's to report. The pump of every robot's runtime."""
    while not stopping():
        try:
            async for frame in camera.frames(timeout_s=1.0):
                await on_frame(frame)
                if stopping():
                    return
        except CameraTimeout:
            continue  # the watchdog reports staleness; keep listening
        except CameraError as e:
            fault("camera_error", str(e))
            await asyncio.sleep(0.2)
            continue
        # frames() ended: the camera was closed or a finite source ran out. Looping on
        # would spin without ever yielding to the loop; the watchdog reports the staleness.
        event("camera ended: no more frames")
        return


class _Consumer:
    def __init__(self, feed: FrameFeed) -> None:
        self.feed = feed

    def __enter__(self) -> _Consumer:
        self.feed.consumers += 1
        return self

    def __exit__(self, *exc: object) -> None:
        self.feed.consumers -= 1
