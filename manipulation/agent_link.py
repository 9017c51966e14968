"""The arm agent's side of the Zenoh contract (docs/manipulation.md): payload parsing,
the latest-command slot, and the hand-off of queries to the agent's loop thread.

Zenoh calls back on its own threads; the :class:`~manipulation.arm.Arm` is single-threaded.
So callbacks here only decode and validate; anything that touches the arm (render, world,
reset) is queued on :class:`LoopTasks` and run by the agent loop between ticks, and the
callback waits for the answer. A payload that does not validate is rejected with a logged
error naming the field and value (:class:`RejectLog`); nothing a client sends can raise
out of a callback.
"""

from __future__ import annotations

import concurrent.futures
import logging
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import zenoh

from i2s_flight.link import keys
from i2s_flight.link.codec import (
    PayloadError,
    TwistCommand,
    decode_json,
    decode_twist,
    encode_frame,
)
from i2s_flight.types import Frame

log = logging.getLogger("manipulation.agent")


# ---------------------------------------------------------------------------- payloads


def parse_gripper(data: bytes) -> bool:
    """``{"closed": true}`` -> True; PayloadError naming the field otherwise."""
    obj = decode_json(data, expect=dict)
    if "closed" not in obj:
        raise PayloadError(f"gripper.closed: missing (keys: {sorted(obj)})")
    closed = obj["closed"]
    if not isinstance(closed, bool):
        raise PayloadError(f"gripper.closed: expected true or false, got {closed!r}")
    return closed


def parse_reset(data: bytes) -> tuple[str, int]:
    """``{"task": "red_cube", "seed": 3}`` -> ("red_cube", 3)."""
    obj = decode_json(data, expect=dict)
    task, seed = obj.get("task"), obj.get("seed", 0)
    if not isinstance(task, str) or not task:
        raise PayloadError(f"reset.task: expected a task name, got {task!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise PayloadError(f"reset.seed: expected an integer >= 0, got {seed!r}")
    return task, seed


def parse_ack(data: bytes) -> int:
    """``{"index": n}`` (the contract), or a bare ``n`` (what ``ZenohCamera.done`` sends)."""
    obj = decode_json(data, expect=None)
    index = obj.get("index") if isinstance(obj, dict) else obj
    if isinstance(index, bool) or not isinstance(index, int) or index < 0:
        raise PayloadError(f"lockstep ack.index: expected an integer >= 0, got {index!r}")
    return index


class RejectLog:
    """Counts rejected payloads per kind and logs them: every one, up to ``per_s`` lines a
    second per kind (a flood of garbage must not flood the log); the next line says how
    many were not logged."""

    def __init__(self, per_s: int = 10) -> None:
        self.per_s = per_s
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self._window: dict[str, tuple[float, int, int]] = {}  # kind -> (start, logged, skipped)

    def reject(self, kind: str, key: str, error: Exception) -> None:
        now = time.monotonic()
        with self._lock:
            self.counts[kind] = self.counts.get(kind, 0) + 1
            start, logged, skipped = self._window.get(kind, (now, 0, 0))
            if now - start >= 1.0:
                start, logged = now, 0
            if logged >= self.per_s:
                self._window[kind] = (start, logged, skipped + 1)
                return
            self._window[kind] = (start, logged + 1, 0)
        more = f" ({skipped} more not logged)" if skipped else ""
        log.error("rejected %s on %s: %s%s", kind, key, error, more)

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self.counts)


# ---------------------------------------------------------------------------- the command


@dataclass(frozen=True)
class ReceivedTwist:
    command: TwistCommand
    received_wall_s: float  # time.monotonic() at arrival
    received_clock_s: float  # the agent clock at arrival


class LatestTwist:
    """The newest valid twist command (written by Zenoh's thread, read by the loop)."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._latest: ReceivedTwist | None = None
        self.received = 0

    def put(self, command: TwistCommand, clock_s: float) -> None:
        with self._lock:
            self._latest = ReceivedTwist(command, time.monotonic(), clock_s)
            self.received += 1

    def get(self) -> ReceivedTwist | None:
        with self._lock:
            return self._latest

    def clear(self) -> None:
        with self._lock:
            self._latest = None


def twist_subscriber(
    latest: LatestTwist, rejects: RejectLog, key: str, clock: Callable[[], float]
) -> Callable[[Any], None]:
    """The callback for the twist key: decode, validate, store; a rejected twist is no
    command (it does not refresh the timeout)."""

    def on_sample(sample: Any) -> None:
        try:
            command = decode_twist(sample.payload.to_bytes())
        except Exception as e:  # PayloadError, or anything odd about the sample itself
            rejects.reject("twist", key, e)
            return
        latest.put(command, clock())

    return on_sample


def inbox_subscriber(
    session: Any, key_expr: str, handlers: dict[str, Callable[[Any], None]]
) -> Any:
    """ONE subscriber for every key the agent takes in, dispatching by key.

    zenoh-python runs each subscriber's callbacks on its own thread, so samples on two
    subscribers can be handled out of order (measured: 1 in 10 acks before the twist that
    was put just before it). One subscriber keeps the order in which a client put them:
    a core's twist for frame n is in the slot before its ack of n releases the next tick.
    ``allowed_origin=REMOTE``: the agent's own frames and state are not delivered back.
    """

    def on_sample(sample: Any) -> None:
        handler = handlers.get(str(sample.key_expr))
        if handler is not None:
            handler(sample)

    return session.declare_subscriber(key_expr, on_sample, allowed_origin=zenoh.Locality.REMOTE)


# ---------------------------------------------------------------------------- loop tasks


class AgentStopping(RuntimeError):
    """The agent is shutting down and will not serve the request."""


class LoopTasks:
    """Calls handed from other threads to the agent's loop thread, which runs them with
    :meth:`run_pending` between ticks (and while it waits for an ack or the wall clock)."""

    def __init__(self) -> None:
        self._queue: queue.Queue[tuple[Callable[[], Any], concurrent.futures.Future[Any]]] = (
            queue.Queue()
        )
        self._closed = False

    def call(self, fn: Callable[[], Any], timeout_s: float) -> Any:
        """Run ``fn`` on the loop thread and return its result (or raise its exception);
        TimeoutError if the loop did not get to it within ``timeout_s``."""
        if self._closed:
            raise AgentStopping("the agent is stopping")
        future: concurrent.futures.Future[Any] = concurrent.futures.Future()
        self._queue.put((fn, future))
        try:
            return future.result(timeout_s)
        except concurrent.futures.TimeoutError:
            future.cancel()
            raise TimeoutError(
                f"the agent loop did not serve the request within {timeout_s} s"
            ) from None

    def run_pending(self, wait_s: float = 0.0) -> int:
        """Run every queued call; wait up to ``wait_s`` for the first one. Returns how many ran."""
        ran = 0
        timeout: float | None = wait_s if wait_s > 0 else None
        while True:
            try:
                if timeout is not None and ran == 0:
                    fn, future = self._queue.get(timeout=timeout)
                else:
                    fn, future = self._queue.get_nowait()
            except queue.Empty:
                return ran
            if not future.set_running_or_notify_cancel():
                continue  # the caller gave up waiting
            try:
                future.set_result(fn())
            except BaseException as e:  # handed to the caller, who replies with the error
                future.set_exception(e)
            ran += 1

    def close(self) -> None:
        self._closed = True
        while True:
            try:
                _, future = self._queue.get_nowait()
            except queue.Empty:
                return
            if future.set_running_or_notify_cancel():
                future.set_exception(AgentStopping("the agent is stopping"))


def serve_query(
    name: str,
    handle: Callable[[bytes], bytes],
    rejects: RejectLog,
) -> Callable[[Any], None]:
    """A queryable callback: ``handle(request payload) -> reply payload``. A request it
    cannot serve gets an error reply naming the reason; the callback never raises."""

    def on_query(query: Any) -> None:
        key = str(query.key_expr)
        try:
            payload = query.payload
            reply = handle(b"" if payload is None else payload.to_bytes())
        except Exception as e:
            if isinstance(e, PayloadError):
                rejects.reject(name, key, e)
            else:
                log.warning("%s query on %s failed: %s: %s", name, key, type(e).__name__, e)
            try:
                query.reply_err(f"{type(e).__name__}: {e}".encode())
            except Exception:
                log.exception("%s query on %s: could not send the error reply", name, key)
            return
        try:
            query.reply(query.key_expr, reply)
        except Exception:
            log.exception("%s query on %s: could not send the reply", name, key)

    return on_query


class FramePublisher:
    """One camera's frames on ``keys.camera(robot, name)``. Lockstep blocks on a congested
    link (every frame matters); realtime drops instead (never stall the control loop)."""

    def __init__(self, session: Any, robot: str, name: str, block: bool) -> None:
        cc = zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP
        self.key = keys.camera(robot, name)
        self._pub = session.declare_publisher(self.key, congestion_control=cc, express=True)

    def publish(self, frame: Frame) -> None:
        self._pub.put(encode_frame(frame))

    def undeclare(self) -> None:
        self._pub.undeclare()
