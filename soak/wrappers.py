"""App-side fault wrappers: a camera that drops out and a foresight that answers late.

Each wraps the real backend (built by the mission's wiring) and is switched by the
injector through a :class:`FaultSwitch`. Both keep their backend's contract: the camera
still yields frames in order with latest-frame semantics and measures its age from the
last frame it let through; the foresight stays cancellation-safe.

A dropped frame is still acknowledged to the backend (``done``): a lockstep simulator
runs on, as the world does when a real camera fails, instead of waiting for the app. It
is acknowledged at real time (:class:`AckPacer`), as the world runs on: acknowledged at
once, the simulator ran 7 times faster than the app's wall clock, so the 1 s (wall)
stale-camera limit let the last velocity setpoint fly 7 simulated seconds, 2 m, into the
door frame (the soak's mission 2, seed 0) before the app could hold.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass, field
from typing import Any

from i2s_flight.app.ack_pacer import AckPacer
from i2s_flight.camera.base import STALE_AFTER_S, Camera, CameraStats, CameraTimeout
from i2s_flight.foresight.base import Foresight, Observation, Subgoal
from i2s_flight.types import Frame


@dataclass
class FaultSwitch:
    """On or off, with the fault's parameters; flipped by the injector on the event loop."""

    on: bool = False
    params: dict[str, Any] = field(default_factory=dict)
    hits: int = 0  # frames dropped / answers delayed while on

    def set(self, on: bool, **params: Any) -> None:
        self.on = on
        self.params = dict(params) if on else {}


class DropoutCamera:
    """The wrapped camera, silent while ``switch.on``."""

    def __init__(
        self, inner: Camera, switch: FaultSwitch, clock: Callable[[], float] = time.monotonic
    ) -> None:
        self.inner = inner
        self.switch = switch
        self.name = f"dropout({inner.name})"
        self._clock = clock
        self._passed_at = -math.inf  # camera clock: arrival of the newest frame let through
        self._latest: Frame | None = None
        self._pacer = AckPacer()  # dropped frames are acknowledged at real time

    async def start(self) -> None:
        await self.inner.start()

    async def close(self) -> None:
        await self.inner.close()

    async def __aenter__(self) -> DropoutCamera:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def _let_through(self, frame: Frame) -> bool:
        if self.switch.on:
            self.switch.hits += 1
            # Dropped, but the simulator must not wait for it; nor may it race ahead.
            if self.lockstep:
                delay_s = self._pacer.delay_s(frame.stamp_s, self._clock())
                if delay_s > 0.0:
                    await asyncio.sleep(delay_s)
            self.inner.done(frame)
            return False
        self._pacer.reset()  # the next drop-out starts pacing afresh
        self._passed_at = self._clock() - self.inner.age_s()
        self._latest = frame
        return True

    async def frames(
        self, timeout_s: float = 1.0, max_age_s: float = STALE_AFTER_S
    ) -> AsyncIterator[Frame]:
        async for frame in self.inner.frames(timeout_s, max_age_s):
            if await self._let_through(frame):
                yield frame

    async def latest(self, timeout_s: float = 1.0, max_age_s: float = STALE_AFTER_S) -> Frame:
        deadline = self._clock() + timeout_s
        while True:
            left = deadline - self._clock()
            frame = await self.inner.latest(max(0.0, left), max_age_s)
            if await self._let_through(frame):
                return frame
            if left <= 0:
                raise CameraTimeout(f"camera {self.name!r}: dropped out (soak fault)")
            await asyncio.sleep(min(0.02, left))

    def latest_nowait(self) -> Frame | None:
        return self._latest

    def age_s(self) -> float:
        return self._clock() - self._passed_at

    def is_stale(self, max_age_s: float = STALE_AFTER_S) -> bool:
        return not self.age_s() <= max_age_s

    @property
    def lockstep(self) -> bool:
        """The backend's: the runtime paces acknowledgements only for a lockstep camera,
        and hiding it let the simulator run up to 15x the app's wall-clock setpoints."""
        return bool(getattr(self.inner, "lockstep", False))

    def done(self, frame: Frame) -> None:
        self.inner.done(frame)

    def stats(self) -> CameraStats:
        return self.inner.stats()


class DelayedForesight:
    """The wrapped foresight; a subgoal asked for while ``switch.on`` comes
    ``params["delay_s"]`` late, or never (``params["never"]``) until cancelled."""

    def __init__(self, inner: Foresight, switch: FaultSwitch) -> None:
        self.inner = inner
        self.switch = switch
        self.name = inner.name
        self.privileged = inner.privileged

    def reset(self) -> None:
        self.inner.reset()

    async def imagine(self, observation: Observation, prompt: str) -> Subgoal:
        if self.switch.on:
            self.switch.hits += 1
            if self.switch.params.get("never"):
                await asyncio.Event().wait()  # a hung server; the caller's deadline cancels it
            await asyncio.sleep(float(self.switch.params.get("delay_s") or 0.0))
        return await self.inner.imagine(observation, prompt)

    async def close(self) -> None:
        await self.inner.close()
