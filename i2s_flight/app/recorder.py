"""The live side of a flight's recording: a worker thread that feeds
:class:`~i2s_flight.app.recording.FlightRecording` from the flight log's writes, the run
folder's images and the camera's frames, and the live view that serves it on loopback.

Nothing here blocks the control loop: the taps (:meth:`LiveRecorder.on_record`,
:meth:`~LiveRecorder.on_image`, :meth:`~LiveRecorder.on_frame`) only put a reference on a
bounded queue and drop the item (counted in ``dropped``) when it is full; converting,
JPEG-encoding and writing happen on the worker thread. The worker flushes the file every
:data:`FLUSH_EVERY_S`, so a SIGKILL leaves a ``flight.rrd`` that Rerun's reader opens up to
the last flush (it has no footer then; :class:`rerun.chunk.RrdReader` reads it all the same).
"""

from __future__ import annotations

import collections
import contextlib
import ipaddress
import logging
import math
import os
import socket
import threading
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import quote

from i2s_flight.app.recording import (
    CAMERA_EVERY,
    RECORDING_NAME,
    FlightRecording,
    file_sink,
    read_judge,
)

log = logging.getLogger(__name__)

FLUSH_EVERY_S = 0.5
POLL_S = 0.02
WORKER_NICE = 10
QUEUE_SIZE = 2048
DEFAULT_WEB_PORT = 9090
DEFAULT_GRPC_PORT = 0
"""The relay the web viewer reads from: 0 picks a free port (the viewer's URL names it)."""


def free_tcp_port(host: str) -> int:
    """A port free on ``host`` now. Rerun's relay takes port 0 but then names port 0 in
    its URI, so the port is picked here."""
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


def check_view_host(host: str) -> str:
    """The live view's bind address: loopback only. Rerun's web viewer and relay speak
    plain HTTP and gRPC without TLS or access control, so an address off this machine is
    refused, as a plaintext Zenoh listen off loopback is (docs/security.md); reach it from
    elsewhere through an SSH tunnel."""
    try:
        ip = ipaddress.ip_address(host)
    except ValueError:
        if host == "localhost":
            return "127.0.0.1"
        raise ValueError(f"--view-host: expected a loopback IP address, got {host!r}") from None
    if not ip.is_loopback:
        raise ValueError(
            f"--view-host {host}: the live view has no TLS, so it serves on loopback only "
            "(127.0.0.1 or ::1); use an SSH tunnel (ssh -L 9090:127.0.0.1:9090 ...) to watch "
            "from another machine"
        )
    return host


@dataclass
class LiveView:
    """Rerun's web viewer and a relay holding the live streams, both on loopback."""

    host: str = "127.0.0.1"
    web_port: int = DEFAULT_WEB_PORT
    grpc_port: int = DEFAULT_GRPC_PORT

    def sink(self) -> Any:
        import rerun as rr

        self.host = check_view_host(self.host)
        port = self.grpc_port or free_tcp_port(self.host)
        self._sink = rr.RelayServerSink(bind_ip=self.host, port=port)
        return self._sink

    def start_web(self) -> str:
        """Serve the web viewer (it ships in the rerun-sdk wheel); returns the URL to open."""
        import rerun as rr

        uri = str(self._sink.uri)
        rr.serve_web_viewer(
            bind_ip=self.host, web_port=self.web_port, open_browser=False, connect_to=uri
        )
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.web_port}/?url={quote(uri, safe='')}"


class LiveRecorder:
    """Writes ``<run>/flight.rrd`` (and serves ``view``, when given) while a flight runs.

    ``clock``: the flight log's clock (sim time in SITL): it stamps images and camera
    frames, which have no log record of their own. ``camera_every``: one camera frame in
    this many is recorded."""

    def __init__(
        self,
        run_dir: Path,
        *,
        clock: Callable[[], float] | None = None,
        view: LiveView | None = None,
        camera_every: int = CAMERA_EVERY,
        queue_size: int = QUEUE_SIZE,
    ) -> None:
        if camera_every < 1:
            raise ValueError(f"LiveRecorder.camera_every: must be >= 1, got {camera_every}")
        self.run_dir = Path(run_dir)
        self.path = self.run_dir / RECORDING_NAME
        self._clock = clock or (lambda: math.nan)
        self.camera_every = camera_every
        sinks = [file_sink(self.path)]
        if view is not None:
            sinks.append(view.sink())
        self.recording = FlightRecording(sinks)
        self.url = view.start_web() if view is not None else None
        # A deque, not a queue.Queue: an append takes no lock and wakes no thread, so a tap
        # never hands the GIL to the worker (a Queue's notify did: 0.3 ms per servo step
        # in benchmarks/control_loop.py); the worker polls it every POLL_S instead.
        self._queue: collections.deque[tuple[str, Any, float] | None] = collections.deque()
        self._queue_size = queue_size
        self.dropped = 0
        self.frames_seen = 0
        self.failed: str | None = None
        self._closed = False
        self._worker = threading.Thread(target=self._work, name="flight-recorder", daemon=True)
        self._worker.start()

    def attach(self, flightlog: Any, run: Any) -> None:
        """Tap ``flightlog``'s writes and ``run``'s saved images, on the log's clock."""
        self._clock = flightlog.now
        flightlog.listeners.append(self.on_record)
        run.image_listeners.append(self.on_image)

    def tee(self, camera: Any) -> Any:
        """``camera``, with each frame it yields handed to :meth:`on_frame` too."""
        return TeeCamera(camera, self.on_frame)

    # ---------------------------------------------------------------- the taps (any thread)

    def _offer(self, what: str, item: Any, t_s: float) -> None:
        if self._closed:
            return
        if len(self._queue) >= self._queue_size:
            self.dropped += 1  # the recording loses it; the flight never waits
            return
        self._queue.append((what, item, t_s))

    def on_record(self, record: dict[str, Any]) -> None:
        """A flight log record, as :meth:`FlightLog.write` queued it."""
        self._offer("record", record, math.nan)

    def on_image(self, rel_path: Path, image: Any) -> None:
        """An image the run folder saved: subgoals and reached views are recorded."""
        parts = Path(rel_path).parts
        which = {"subgoals": "subgoal", "reached": "reached"}.get(
            parts[1] if len(parts) > 2 else ""
        )
        if which is not None:
            self._offer(which, image, self._now())

    def on_frame(self, frame: Any) -> None:
        """A camera frame as the runtime receives it: every ``camera_every``-th is kept."""
        self.frames_seen += 1
        if (self.frames_seen - 1) % self.camera_every == 0:
            self._offer("camera", frame, self._now())

    def _now(self) -> float:
        try:
            return float(self._clock())
        except Exception:  # the clock is the autopilot's; before it connects there is none
            return math.nan

    # ---------------------------------------------------------------- the worker

    def _work(self) -> None:
        # Below the loop and the controller's threads for the CPU (Linux: a thread's own
        # nice value); a view of the flight may lag, the flight may not.
        with contextlib.suppress(AttributeError, OSError):
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), WORKER_NICE)
        rec = self.recording
        last_flush = time.monotonic()
        while True:
            try:
                item = self._queue.popleft()
            except IndexError:
                time.sleep(POLL_S)
                item = ("idle", None, math.nan)
            if item is None:
                return
            what, obj, t_s = item
            try:
                if what == "record":
                    rec.record(obj)
                elif what == "camera":
                    rec.camera(obj.rgb, t_s, pose_true=getattr(obj, "pose_true", None))
                elif what in ("subgoal", "reached"):
                    rec.image(what, t_s, rgb=obj)
                if time.monotonic() - last_flush >= FLUSH_EVERY_S:
                    rec.flush(timeout_s=1.0)
                    last_flush = time.monotonic()
            except Exception as e:  # the recording is a view: never fail the flight on it
                if self.failed is None:
                    log.warning("flight recording: %s: %s", type(e).__name__, e)
                self.failed = f"{type(e).__name__}: {e}"

    def close(self) -> dict[str, Any]:
        """Drain the queue, add the SITL judge's world and true trajectory (written by
        then), flush and close the file. Blocks: call it off the event loop."""
        if not self._closed:
            self._closed = True
            self._queue.append(None)
            self._worker.join()
            judge = read_judge(self.run_dir)
            with contextlib.suppress(Exception):
                if judge is not None:
                    self.recording.world(judge)
            self.recording.close()
        return {
            "path": str(self.path),
            "counts": dict(self.recording.counts),
            "dropped": self.dropped,
            "camera_every": self.camera_every,
            "failed": self.failed,
        }


class TeeCamera:
    """A camera that hands each frame it yields to ``on_frame`` as well (the recorder's
    tap, which only queues it); everything else is the wrapped camera's."""

    def __init__(self, camera: Any, on_frame: Callable[[Any], None]) -> None:
        self._camera = camera
        self._on_frame = on_frame

    def __getattr__(self, name: str) -> Any:
        return getattr(self._camera, name)

    async def frames(self, *args: Any, **kwargs: Any) -> AsyncIterator[Any]:
        async for frame in self._camera.frames(*args, **kwargs):
            self._on_frame(frame)
            yield frame


def open_recording(run_dir: Path, opts: Any, console: Any) -> LiveRecorder | None:
    """The flight's recorder, per the options (``record``, ``view``, ``view_host``,
    ``view_port``): None when recording is off. A recording that cannot start (rerun-sdk
    missing, the view's port taken) is reported and the flight flies without it."""
    if not (opts.record or opts.view):
        return None
    view = LiveView(opts.view_host, opts.view_port) if opts.view else None
    try:
        recorder = LiveRecorder(run_dir, view=view)
    except Exception as e:
        console.print(
            f"no flight recording: {type(e).__name__}: {e}",
            style="yellow",
            markup=False,
            soft_wrap=True,
        )
        return None
    if recorder.url is not None:
        console.print(f"live view: {recorder.url}", markup=False, soft_wrap=True)
    return recorder


def close_recording(recorder: LiveRecorder | None) -> dict[str, Any] | None:
    """Close it (after the simulator stopped: its judge's record holds the world and the
    true path) and return what the summary keeps of it."""
    if recorder is None:
        return None
    try:
        return recorder.close()
    except Exception as e:
        log.warning("flight recording: closing failed: %s: %s", type(e).__name__, e)
        return {"path": str(recorder.path), "failed": f"{type(e).__name__}: {e}"}
