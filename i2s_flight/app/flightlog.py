"""The run folder and the JSONL flight log: everything a flight did, readable after a crash.

A run lives in ``<root>/<timestamp>_<name>/``::

    runs/20250101-120000_door_cross/
      flight.jsonl        one JSON object per line: {"t_s": ..., "kind": ..., ...}
      summary.json        written at the end (atomically)
      images/<sub>/*.png  frames, subgoals, ... (cv2.imwrite)
      plots/*.png         run_plots.plot_run(): photometric error and speeds per servo step

Nothing here blocks the caller (the asyncio loop, on the setpoint path): :meth:`FlightLog.write`
turns the record into its JSON line and queues it; one writer thread per log writes the lines
in order and flushes them to the OS whenever it has caught up, and at least every
``FLUSH_INTERVAL_S`` (0.2 s) under a stream that never lets it catch up. So a killed process
(SIGKILL, OOM) keeps every record written more than 0.2 s before the kill (plus however long
the OS kept the writer thread off the CPU); usually all but the last few milliseconds.
``os.fsync`` every ``fsync_every`` lines (and after every ``fault``) keeps them across a power
cut too. :meth:`FlightLog.close` (or interpreter exit) drains the queue, fsyncs and closes.
:func:`read_log` drops a truncated last line.

Taps: ``FlightLog.listeners`` see each record as it is queued, ``RunFolder.image_listeners``
each image once written; the flight's Rerun recording (:mod:`.recorder`) is fed from them,
and each tap only queues what it is given.

Record kinds and the fields their helpers write:

- ``setpoint``: ``requested``/``sent`` (``v_level_frd_m_s``, ``yaw_rate_rad_s``),
  ``reasons``, ``clipped``, ``source``
- ``telemetry``: ``p_ned_m``, ``v_ned_m_s``, ``yaw_rad``, ``in_air``, ``stamp_s``
- ``servo``: ``step``, ``subgoal``, ``photometric_error``, ``v_m_s``, ``w_rad_s``,
  ``frame``, ``speed_m_s``, ``rot_speed_rad_s``
- ``skill``: ``name``, ``status``; ``event``: ``message``; ``fault``: ``message``, ``error``,
  ``traceback``

Non-finite floats are written as the strings ``"nan"``, ``"inf"``, ``"-inf"`` (strict JSON).
"""

from __future__ import annotations

import atexit
import contextlib
import dataclasses
import json
import math
import os
import queue
import threading
import time
import traceback
import weakref
from collections.abc import Callable, Iterable, Iterator, Mapping
from datetime import datetime, timezone
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from i2s_flight.safety import GovernorResult, VehicleSnapshot
    from i2s_flight.types import BodyVelocityCommand, Twist

KINDS: tuple[str, ...] = ("setpoint", "telemetry", "servo", "subgoal", "skill", "event", "fault")
LOG_NAME = "flight.jsonl"
SUMMARY_NAME = "summary.json"
FLUSH_INTERVAL_S = 0.2
"""The writer thread flushes at least this often while lines keep coming (and at once when
it has caught up): the most a SIGKILL loses, the OS's scheduling aside."""


# ---------------------------------------------------------------------------- JSON


def to_jsonable(obj: Any) -> Any:
    """Plain JSON types from numpy arrays and scalars, dataclasses, paths, tuples, sets."""
    if obj is None or isinstance(obj, (bool, str, int)):
        return obj
    if isinstance(obj, float):
        if math.isfinite(obj):
            return obj
        return "nan" if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    if isinstance(obj, np.generic):
        return to_jsonable(obj.item())
    if isinstance(obj, np.ndarray):
        return [to_jsonable(x) for x in obj.tolist()]
    if isinstance(obj, Mapping):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [to_jsonable(x) for x in obj]
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: to_jsonable(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, Path):
        return str(obj)
    return repr(obj)


def _command(cmd: BodyVelocityCommand) -> dict[str, Any]:
    return {
        "v_level_frd_m_s": to_jsonable(cmd.v_level_frd_m_s),
        "yaw_rate_rad_s": to_jsonable(float(cmd.yaw_rate_rad_s)),
    }


# ---------------------------------------------------------------------------- the log


class FlightLog:
    """Append-only JSONL log; one JSON object per line, written by a thread of its own.

    ``clock`` gives ``t_s`` (seconds) for records written without one: pass the sim clock
    in simulation; the default is a monotonic clock that reads 0 when the log opens.
    ``fsync_every``: ``os.fsync`` after this many lines (1: every line; 0: only on close).
    ``flush_interval_s``: see :data:`FLUSH_INTERVAL_S`.
    Thread-safe. Use as a context manager or call :meth:`close`.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        clock: Callable[[], float] | None = None,
        fsync_every: int = 20,
        flush_interval_s: float = FLUSH_INTERVAL_S,
    ) -> None:
        if fsync_every < 0:
            raise ValueError(f"FlightLog.fsync_every: must be >= 0, got {fsync_every}")
        if not flush_interval_s > 0:
            raise ValueError(f"FlightLog.flush_interval_s: must be > 0, got {flush_interval_s}")
        self.path = Path(path)
        if clock is None:
            t0 = time.monotonic()

            def clock() -> float:
                return time.monotonic() - t0

        self._clock = clock
        self._lock = threading.Lock()  # orders the queue; taken for a put, never for I/O
        self._closed = False
        self._error: BaseException | None = None
        self.path.parent.mkdir(parents=True, exist_ok=True)
        file = open(self.path, "x", encoding="utf-8")  # noqa: SIM115 (the writer closes it)
        self._queue: queue.SimpleQueue[tuple[str, bool] | None] = queue.SimpleQueue()
        self._writer = threading.Thread(
            target=_write_lines,
            args=(file, self._queue, fsync_every, flush_interval_s, self._failed),
            name=f"flightlog-{self.path.name}",
            daemon=True,  # closed at exit by _close_open_logs, before daemons are stopped
        )
        self.lines_written = 0  # lines accepted (queued); the writer thread writes them in order
        # Taps that see each record as it is queued (the live recording's): each must only
        # queue it, never wait, as write() runs on the control loop.
        self.listeners: list[Callable[[dict[str, Any]], None]] = []
        self._writer.start()
        _OPEN_LOGS.add(self)
        self.event(
            "log opened",
            wall_time_utc=datetime.now(timezone.utc).isoformat(timespec="milliseconds"),
            pid=os.getpid(),
        )

    @property
    def closed(self) -> bool:
        return self._closed

    def _failed(self, error: BaseException) -> None:
        self._error = error

    def write(self, kind: str, /, *, t_s: float | None = None, **fields: Any) -> dict[str, Any]:
        """Queue one record ``{"t_s", "kind", **fields}`` and return it (as it will be
        written). Never waits for the disk; raises if the writer thread has failed."""
        if kind not in KINDS:
            raise ValueError(f"FlightLog.write: kind must be one of {KINDS}, got {kind!r}")
        for reserved in ("t_s", "kind"):
            if reserved in fields:
                raise ValueError(f"FlightLog.write: field {reserved!r} is reserved")
        record: dict[str, Any] = {
            "t_s": to_jsonable(float(self._clock() if t_s is None else t_s)),
            "kind": kind,
        }
        record.update(to_jsonable(fields))
        line = json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n"
        with self._lock:
            if self._closed:
                raise ValueError(f"FlightLog {self.path}: write after close")
            if self._error is not None:
                raise OSError(f"FlightLog {self.path}: the writer failed: {self._error}")
            self._queue.put((line, kind == "fault"))
            self.lines_written += 1
        for listener in self.listeners:
            listener(record)
        return record

    def now(self) -> float:
        """The log's clock (``t_s`` of a record written now)."""
        return float(self._clock())

    # Helpers, one per kind: the fields other modules and plot_run() rely on.

    def setpoint(
        self, requested: BodyVelocityCommand, result: GovernorResult, *, t_s: float | None = None
    ) -> dict[str, Any]:
        return self.write(
            "setpoint",
            t_s=t_s,
            requested=_command(requested),
            sent=_command(result.command),
            reasons=list(result.reasons),
            clipped=result.clipped,
            source=requested.source,
        )

    def telemetry(self, vehicle: VehicleSnapshot, *, t_s: float | None = None) -> dict[str, Any]:
        return self.write(
            "telemetry",
            t_s=t_s,
            p_ned_m=vehicle.p_ned_m,
            v_ned_m_s=vehicle.v_ned_m_s,
            yaw_rad=vehicle.yaw_rad,
            in_air=vehicle.in_air,
            stamp_s=vehicle.stamp_s,
        )

    def servo(
        self,
        *,
        step: int,
        subgoal: int,
        photometric_error: float,
        twist: Twist,
        t_s: float | None = None,
        **extra: Any,
    ) -> dict[str, Any]:
        """One control step: ``step`` counts over the whole run, ``subgoal`` from 0."""
        return self.write(
            "servo",
            t_s=t_s,
            step=int(step),
            subgoal=int(subgoal),
            photometric_error=float(photometric_error),
            v_m_s=twist.v_m_s,
            w_rad_s=twist.w_rad_s,
            frame=twist.frame,
            speed_m_s=float(np.linalg.norm(twist.v_m_s)),
            rot_speed_rad_s=float(np.linalg.norm(twist.w_rad_s)),
            **extra,
        )

    def skill(
        self, name: str, status: str, *, t_s: float | None = None, **extra: Any
    ) -> dict[str, Any]:
        """A skill step changed state: ``status`` is e.g. start, done, failed, aborted."""
        return self.write("skill", t_s=t_s, name=name, status=status, **extra)

    def event(self, message: str, *, t_s: float | None = None, **extra: Any) -> dict[str, Any]:
        return self.write("event", t_s=t_s, message=message, **extra)

    def fault(
        self,
        message: str,
        *,
        exc: BaseException | None = None,
        t_s: float | None = None,
        **extra: Any,
    ) -> dict[str, Any]:
        """Something went wrong; always fsync'd at once."""
        if exc is not None:
            extra["error"] = f"{type(exc).__name__}: {exc}"
            extra["traceback"] = "".join(traceback.format_exception(exc))
        return self.write("fault", t_s=t_s, message=message, **extra)

    def close(self) -> None:
        """Write what is queued, fsync, close the file; blocks until done (call it off the
        loop, ``await asyncio.to_thread(log.close)``, where a flight's loop still runs)."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._queue.put(None)
        self._writer.join()
        _OPEN_LOGS.discard(self)
        if self._error is not None:
            raise OSError(f"FlightLog {self.path}: the writer failed: {self._error}")

    def __enter__(self) -> FlightLog:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc is not None and not self.closed and not isinstance(exc, KeyboardInterrupt):
            self.fault("unhandled exception", exc=exc)
        self.close()


def _write_lines(
    file: Any,
    lines: queue.SimpleQueue[tuple[str, bool] | None],
    fsync_every: int,
    flush_interval_s: float,
    failed: Callable[[BaseException], None],
) -> None:
    """The writer thread: take what is queued (up to ``_BATCH`` lines, or what came within
    ``flush_interval_s``), write it in queue order in one go and flush it; fsync every
    ``fsync_every`` lines and after a fault; at the ``None`` that :meth:`FlightLog.close`
    queues, fsync and close."""
    unsynced = 0
    end = False
    try:
        while not end:
            batch = [lines.get()]
            started = time.monotonic()
            while batch[-1] is not None and len(batch) < _BATCH:
                try:
                    batch.append(lines.get_nowait())
                except queue.Empty:
                    break
                if time.monotonic() - started >= flush_interval_s:
                    break
            end = batch[-1] is None
            items = [item for item in batch if item is not None]
            file.write("".join(line for line, _ in items))
            file.flush()  # in the OS now: survives the process being killed
            unsynced += len(items)
            if end or any(sync for _, sync in items) or 0 < fsync_every <= unsynced:
                os.fsync(file.fileno())
                unsynced = 0
    except BaseException as e:  # the disk is full, ...: the next write() raises it
        failed(e)
        while not end:  # let close() find the end
            end = lines.get() is None
    finally:
        file.close()


_BATCH = 1000
"""Most lines the writer thread takes per write and flush."""

_OPEN_LOGS: weakref.WeakSet[FlightLog] = weakref.WeakSet()


@atexit.register
def _close_open_logs() -> None:
    """A log nobody closed still reaches the disk when the interpreter exits."""
    for flight_log in list(_OPEN_LOGS):
        with contextlib.suppress(OSError):  # the writer failed: what it wrote stays
            flight_log.close()


def iter_log(path: str | Path) -> Iterator[dict[str, Any]]:
    """Records of a JSONL log in order. A truncated last line (the writer was killed
    mid-write) is dropped; a bad line anywhere else raises ``ValueError`` naming it."""
    path = Path(path)
    data = path.read_bytes()
    lines = data.split(b"\n")
    # After the last "\n" comes either nothing or a line the writer never finished.
    last = len(lines) - 1
    for i, raw in enumerate(lines):
        if not raw.strip():
            continue
        try:
            record = json.loads(raw.decode("utf-8"))
            if not isinstance(record, dict):
                raise ValueError(f"expected a JSON object, got {type(record).__name__}")
        except ValueError as e:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
            if i == last:
                return  # truncated by a kill: everything before it is intact
            raise ValueError(f"{path}:{i + 1}: not a JSON object line: {e}") from None
        yield _migrated(record)


# A setpoint's velocity was logged as ``v_body_frd_m_s`` until 2026-12-21; it is taken in
# the level, yaw-aligned frame (z down), not PX4's body FRD, and is named so now. Old logs
# read as new ones.
_OLD_VELOCITY_KEY, VELOCITY_KEY = "v_body_frd_m_s", "v_level_frd_m_s"


def _migrated(record: dict[str, Any]) -> dict[str, Any]:
    for side in ("requested", "sent"):
        cmd = record.get(side)
        if isinstance(cmd, dict) and _OLD_VELOCITY_KEY in cmd:
            cmd[VELOCITY_KEY] = cmd.pop(_OLD_VELOCITY_KEY)
    return record


def read_log(path: str | Path, kinds: Iterable[str] | None = None) -> list[dict[str, Any]]:
    """All records (optionally only those of ``kinds``); see :func:`iter_log`."""
    wanted = set(kinds) if kinds is not None else None
    return [r for r in iter_log(path) if wanted is None or r.get("kind") in wanted]
