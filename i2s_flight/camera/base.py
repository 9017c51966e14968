"""The Camera protocol, its typed errors, the latest-frame buffer every backend shares, and
the backend registry.

A camera hands the app :class:`~i2s_flight.types.Frame` objects (RGB uint8, the stamp on
the source's clock, the intrinsics K). It keeps only the newest frame: a consumer that
falls behind gets the newest one, and the frames it skipped are counted as ``dropped``.

Staleness is measured on the camera's ``clock`` (wall monotonic by default) from the
moment a frame *arrived*, not from its stamp, so it works whatever clock the source
stamps with (sim time, device time). The rule for the runtime: a frame older than
:data:`STALE_AFTER_S` is never servoed on; ``latest()`` refuses it and raises
:class:`CameraTimeout`, ``is_stale()`` says so without waiting, and the caller holds.
A broken camera therefore ends in a hold, never in a command computed from an old image.

Usage::

    async with CAMERAS.create("zenoh", vehicle="uav0", camera="front") as cam:
        async for frame in cam.frames(timeout_s=1.0):   # CameraTimeout: hold
            ...
            cam.done(frame)                              # lockstep sims wait for this

Backends: ``zenoh`` (the SITL shim's stream, also registered as ``zenoh_stream``),
``opencv`` (V4L2 / GStreamer / RTSP / video file) and ``replay`` (a recorded folder or a
video, for tests). Every backend derives from :class:`BufferedCamera` and passes the
contract suite in ``tests/camera``.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

from i2s_flight.registry import Registry
from i2s_flight.types import Frame

log = logging.getLogger(__name__)

#: A frame that arrived longer ago than this (seconds, camera clock) is stale.
STALE_AFTER_S = 0.5


class CameraError(RuntimeError):
    """A camera could not be opened, was used wrongly, or failed for good."""


class CameraTimeout(CameraError, TimeoutError):
    """No fresh frame within the wait (the stream stopped, the device hangs): hold."""


class CameraEnded(CameraError):
    """A finite source (a recording, a video file) has no more frames."""


@dataclass(frozen=True)
class CameraStats:
    """Counters of one camera since ``start()``.

    ``received``: frames that arrived and were accepted; ``delivered``: frames handed to a
    consumer; ``dropped``: frames replaced by a newer one before anyone took them
    (latest-frame semantics); ``decode_errors``: payloads that were not a valid frame;
    ``read_errors``: failed device reads and rejected frames; ``last_error``: the latest
    problem, in words; ``age_s``: seconds since the newest frame arrived (inf if none).
    """

    received: int = 0
    delivered: int = 0
    dropped: int = 0
    decode_errors: int = 0
    read_errors: int = 0
    last_error: str = ""
    age_s: float = math.inf


@runtime_checkable
class Camera(Protocol):
    """A source of frames with latest-frame semantics (see the module docstring).

    Rules every backend keeps:

    - ``start()`` before anything else (or ``async with``); it raises :class:`CameraError`
      naming the source if the device cannot be opened. ``close()`` is idempotent.
    - Every wait has a timeout and ends in :class:`CameraTimeout`; a finite source that
      ran out ends in :class:`CameraEnded` (``frames()`` simply stops).
    - A frame older than ``max_age_s`` (default :data:`STALE_AFTER_S`) is never returned.
    - Frames of one camera arrive in order; ``frames()`` yields each at most once.
    - Nothing blocks the event loop: devices are read in worker threads and transport
      callbacks are bridged with ``loop.call_soon_threadsafe``.
    """

    name: str

    async def start(self) -> None: ...

    async def close(self) -> None: ...

    async def __aenter__(self) -> Camera: ...

    async def __aexit__(self, *exc: object) -> None: ...

    async def latest(self, timeout_s: float = 1.0, max_age_s: float = STALE_AFTER_S) -> Frame: ...

    def frames(
        self, timeout_s: float = 1.0, max_age_s: float = STALE_AFTER_S
    ) -> AsyncIterator[Frame]: ...

    def latest_nowait(self) -> Frame | None: ...

    def age_s(self) -> float: ...

    def is_stale(self, max_age_s: float = STALE_AFTER_S) -> bool: ...

    def done(self, frame: Frame) -> None: ...

    def stats(self) -> CameraStats: ...


class BufferedCamera:
    """The one-slot, latest-frame buffer and lifecycle every backend builds on.

    A backend implements :meth:`_open` (acquire the device, start delivering) and
    :meth:`_close`, and hands frames in with :meth:`_push` (event-loop thread) or
    :meth:`_push_threadsafe` (any other thread). ``clock`` times arrivals and ages; it
    must be the clock of the process (monotonic wall by default), never the source's.
    """

    name = "camera"

    def __init__(self, *, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._loop: asyncio.AbstractEventLoop | None = None
        self._event: asyncio.Event | None = None
        self._latest: Frame | None = None
        self._received_at = -math.inf
        self._seq = 0  # number of frames accepted so far; the newest frame's sequence number
        self._taken_seq = 0  # the newest sequence number handed to a consumer
        self._ended = False
        self._started = False
        self._closed = False
        self._counts_lock = threading.Lock()  # the counters below are bumped from threads
        self._received = 0
        self._delivered = 0
        self._dropped = 0
        self._decode_errors = 0
        self._read_errors = 0
        self._last_error = ""
        self._last_log_s = -math.inf
        self._unlogged = 0

    # --- backend hooks ----------------------------------------------------------------
    async def _open(self) -> None:
        raise NotImplementedError

    async def _close(self) -> None:
        raise NotImplementedError

    # --- lifecycle ----------------------------------------------------------------------
    async def start(self) -> None:
        """Open the source; raises :class:`CameraError` naming it if that fails."""
        if self._closed:
            raise CameraError(f"camera {self.name!r}: start() after close(); make a new one")
        if self._started:
            return
        self._loop = asyncio.get_running_loop()
        self._event = asyncio.Event()
        await self._open()
        self._started = True

    async def close(self) -> None:
        """Stop delivering and release the source. Safe to call twice."""
        if self._closed:
            return
        self._closed = True
        if self._started:
            await self._close()
        self._wake()

    async def __aenter__(self) -> BufferedCamera:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # --- the consumer side --------------------------------------------------------------
    def latest_nowait(self) -> Frame | None:
        """The newest frame, however old (check :meth:`age_s`), or None before the first."""
        return self._latest

    def age_s(self) -> float:
        """Seconds (camera clock) since the newest frame arrived; inf before the first."""
        return self._clock() - self._received_at

    def is_stale(self, max_age_s: float = STALE_AFTER_S) -> bool:
        """True when there is no frame younger than ``max_age_s``: do not servo, hold."""
        return not self.age_s() <= max_age_s

    def done(self, frame: Frame) -> None:
        """Tell the source that ``frame`` has been handled. Lockstep simulators wait for it;
        for every other source it does nothing."""

    def stats(self) -> CameraStats:
        with self._counts_lock:
            return CameraStats(
                received=self._received,
                delivered=self._delivered,
                dropped=self._dropped,
                decode_errors=self._decode_errors,
                read_errors=self._read_errors,
                last_error=self._last_error,
                age_s=self.age_s(),
            )

    async def latest(self, timeout_s: float = 1.0, max_age_s: float = STALE_AFTER_S) -> Frame:
        """The newest frame no older than ``max_age_s``; waits up to ``timeout_s`` for one.

        Raises :class:`CameraTimeout` (saying how old the newest frame is) when none comes,
        :class:`CameraEnded` when a finite source ran out, :class:`CameraError` when the
        camera is not started or closed.
        """
        frame, seq = await self._wait(0, timeout_s, max_age_s)
        self._take(seq)
        return frame

    async def frames(
        self, timeout_s: float = 1.0, max_age_s: float = STALE_AFTER_S
    ) -> AsyncIterator[Frame]:
        """Each new frame once; of several that arrived since the last one, only the newest
        (the others count as ``dropped``).

        The first one yielded is the current frame if it is fresh. Raises
        :class:`CameraTimeout` if no new fresh frame arrives within ``timeout_s`` of asking
        for it; stops when a finite source has ended or the camera is closed.
        """
        last = 0
        while True:
            try:
                frame, seq = await self._wait(last, timeout_s, max_age_s)
            except CameraEnded:
                return
            except CameraError:
                if self._closed:
                    return
                raise
            last = seq
            self._take(seq)
            yield frame

    async def _wait(self, after_seq: int, timeout_s: float, max_age_s: float) -> tuple[Frame, int]:
        if not (timeout_s >= 0 and max_age_s > 0):
            raise ValueError(
                f"camera {self.name!r}: need timeout_s >= 0 and max_age_s > 0, "
                f"got timeout_s={timeout_s}, max_age_s={max_age_s}"
            )
        loop = self._loop
        if not self._started or loop is None:
            raise CameraError(f"camera {self.name!r}: call start() first (or use 'async with')")
        deadline = loop.time() + timeout_s
        while True:
            if self._closed:
                raise CameraError(f"camera {self.name!r} is closed")
            frame = self._latest
            if frame is not None and self._seq > after_seq and self.age_s() <= max_age_s:
                return frame, self._seq
            if self._ended:
                raise CameraEnded(f"camera {self.name!r}: the source has no more frames")
            left = deadline - loop.time()
            event = self._event
            assert event is not None
            if left > 0:
                # Not asyncio.wait_for: before Python 3.12 it swallows a cancellation that
                # comes as the event fires, and a cancelled consumer would run on for ever.
                waiter = asyncio.create_task(event.wait(), name=f"camera-{self.name}-wait")
                try:
                    done, _ = await asyncio.wait({waiter}, timeout=left)
                finally:
                    waiter.cancel()  # owned: cancelled and awaited whatever way this ends
                    await asyncio.gather(waiter, return_exceptions=True)
                if done:
                    continue
            age = self.age_s()
            newest = (
                "no frame has arrived yet"
                if frame is None
                else f"the newest frame (index {frame.index}) arrived {age:.2f} s ago"
            )
            raise CameraTimeout(
                f"camera {self.name!r}: no new frame younger than {max_age_s} s within "
                f"{timeout_s} s; {newest}"
                + (f"; last error: {self._last_error}" if self._last_error else "")
            )

    def _take(self, seq: int) -> None:
        with self._counts_lock:
            self._delivered += 1
        self._taken_seq = max(self._taken_seq, seq)

    # --- the producer side --------------------------------------------------------------
    def _push(self, frame: Frame, received_s: float | None = None) -> None:
        """Accept a frame (event-loop thread only). ``received_s``: when it arrived, on
        the camera clock (default: now)."""
        if self._closed:
            return
        if self._seq > self._taken_seq:
            with self._counts_lock:
                self._dropped += 1
        self._latest = frame
        self._received_at = self._clock() if received_s is None else received_s
        self._seq += 1
        with self._counts_lock:
            self._received += 1
        self._wake()

    def _push_threadsafe(self, frame: Frame, received_s: float | None = None) -> bool:
        """:meth:`_push` from any thread; False if the event loop is gone."""
        return self._call_threadsafe(
            self._push, frame, self._clock() if received_s is None else received_s
        )

    def _end(self) -> None:
        """The source has no more frames (event-loop thread)."""
        self._ended = True
        self._wake()

    def _end_threadsafe(self) -> bool:
        return self._call_threadsafe(self._end)

    def _call_threadsafe(self, fn: Callable[..., None], *args: Any) -> bool:
        loop = self._loop
        if loop is None or loop.is_closed():
            return False
        try:
            loop.call_soon_threadsafe(fn, *args)
        except RuntimeError:  # the loop closed between the check and the call
            return False
        return True

    def _wake(self) -> None:
        event = self._event
        if event is not None:
            # Waiters hold the old event; a fresh one makes the next wait block again.
            self._event = asyncio.Event()
            event.set()

    def _record_error(self, kind: str, message: str) -> None:
        """Count a decode or read error and log it (the first at once, then at most one
        line per second with the number suppressed). Safe from any thread."""
        now = time.monotonic()
        with self._counts_lock:
            if kind == "decode":
                self._decode_errors += 1
            else:
                self._read_errors += 1
            self._last_error = message
            total = self._decode_errors if kind == "decode" else self._read_errors
            if now - self._last_log_s < 1.0:
                self._unlogged += 1
                return
            suppressed, self._unlogged = self._unlogged, 0
            self._last_log_s = now
        log.error(
            "camera %r: %s error #%d: %s%s",
            self.name,
            kind,
            total,
            message,
            f" ({suppressed} more errors in the last second not logged)" if suppressed else "",
        )


class ThreadedCamera(BufferedCamera):
    """A camera read by one worker thread (blocking device APIs: OpenCV, files).

    Subclasses implement :meth:`_prepare` (open the device, blocking; raise
    :class:`CameraError` naming it), :meth:`_run` (read until ``stop`` is set, hand frames
    in with ``_push_threadsafe``, call ``_end_threadsafe`` when a finite source runs out)
    and :meth:`_release` (called in the worker thread when ``_run`` returns).
    """

    join_timeout_s = 2.0

    def __init__(self, *, clock: Callable[[], float] = time.monotonic) -> None:
        super().__init__(clock=clock)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _prepare(self) -> None:
        raise NotImplementedError

    def _run(self, stop: threading.Event) -> None:
        raise NotImplementedError

    def _release(self) -> None:
        pass

    async def _open(self) -> None:
        await asyncio.to_thread(self._prepare)
        self._thread = threading.Thread(
            target=self._worker, name=f"camera-{self.name}", daemon=True
        )
        self._thread.start()

    def _worker(self) -> None:
        try:
            self._run(self._stop)
        except Exception as e:  # a dead reader shows as a stale camera plus this error
            self._record_error("read", f"reader thread died: {type(e).__name__}: {e}")
            log.exception("camera %r: reader thread died", self.name)
        finally:
            try:
                self._release()
            except Exception:
                log.exception("camera %r: releasing the device failed", self.name)

    async def _close(self) -> None:
        self._stop.set()
        thread = self._thread
        if thread is not None:
            await asyncio.to_thread(thread.join, self.join_timeout_s)
            if thread.is_alive():
                log.warning(
                    "camera %r: reader thread still blocked %.1f s after close(); it releases "
                    "the device when its read returns",
                    self.name,
                    self.join_timeout_s,
                )


CAMERAS: Registry[Camera] = Registry("camera")
