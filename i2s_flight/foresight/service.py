"""The foresight service: any registered Foresight backend, answering on a Zenoh queryable.

``i2s-flight foresight serve --model DIR`` runs it (the CLI builds the backend by name from
``FORESIGHTS`` and calls :func:`serve`); a vehicle asks it through the ``remote`` backend
(:mod:`i2s_flight.foresight.remote`). The payloads are :mod:`i2s_flight.foresight.protocol`.

On :meth:`ForesightService.start` the worker first loads the backend (its ``async
load()``, if it has one: ip2p's weights), then the queryable is declared, so the READY
line of :func:`serve` means warm and the first request is not the slow one.

How a query is served:

1. The queryable's callback (a Zenoh thread) decodes and validates the request. A
   malformed one gets an error reply (``malformed``, the message naming the field) at once;
   nothing a client sends can stop the service.
2. A valid request goes into a bounded queue (``queue_size`` waiting, default 1). Full:
   the error reply ``busy`` at once, so a client never waits behind a long backlog.
3. ONE worker thread takes requests in order and runs the backend's ``imagine`` on its own
   asyncio loop (backends are written for one ``imagine`` at a time), with
   :func:`~i2s_flight.foresight.base.imagine_checked`'s deadline and contract checks. A
   request that queued longer than its ``timeout_s`` gets ``expired`` unserved; a backend
   failure gets ``failed``.
4. The reply (subgoal + info JSON) goes back on the queryable's key; one log line per
   request gives its outcome, the time it queued and the time it took.

This module imports Zenoh only inside :func:`serve` (the session is handed in otherwise).
"""

from __future__ import annotations

import asyncio
import contextlib
import inspect
import logging
import math
import queue
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TextIO

from i2s_flight.foresight.base import Foresight, ForesightError, Subgoal, imagine_checked
from i2s_flight.foresight.protocol import (
    BUSY,
    EXPIRED,
    FAILED,
    MALFORMED,
    STOPPING,
    UNSUPPORTED,
    ImagineRequest,
    decode_request,
    encode_error,
    encode_reply,
    peek_request_id,
)
from i2s_flight.link import keys
from i2s_flight.link.codec import PayloadError
from i2s_flight.link.config import ZenohSettings

log = logging.getLogger(__name__)

#: The longest one subgoal may take on the service, whatever the request asks.
DEFAULT_IMAGINE_TIMEOUT_S = 300.0
_WILDCARDS = ("*", "$", "?", "#")


def check_key(key: str) -> str:
    """A concrete Zenoh key (``i2s/foresight/imagine``): no wildcards, no empty chunks."""
    if (
        not isinstance(key, str)
        or not key
        or any(c in key for c in _WILDCARDS)
        or "" in key.split("/")
        or any(c.isspace() for c in key)
    ):
        raise ValueError(
            f"foresight key {key!r}: expected a concrete key such as {keys.FORESIGHT_IMAGINE!r} "
            "(no wildcards, spaces or empty chunks)"
        )
    return key


@dataclass
class ServiceStats:
    """Counts of what the service answered, and the last 1000 service times (seconds)."""

    received: int = 0
    served: int = 0
    malformed: int = 0
    busy: int = 0
    expired: int = 0
    failed: int = 0
    unsupported: int = 0
    latencies_s: deque[float] = field(default_factory=lambda: deque(maxlen=1000))

    def to_json(self) -> dict[str, Any]:
        lat = sorted(self.latencies_s)
        out: dict[str, Any] = {
            k: getattr(self, k)
            for k in ("received", "served", "malformed", "busy", "expired", "failed", "unsupported")
        }
        if lat:
            out["latency_median_s"] = lat[len(lat) // 2]
            out["latency_max_s"] = lat[-1]
        return out


@dataclass
class _Job:
    query: Any
    request: ImagineRequest
    t_received: float


class _WithOptions:
    """A backend with per-request ``steps``/``seed``: passed as keyword arguments of its
    ``imagine`` where it takes them, else set on its attributes of that name for the
    call and put back after (safe: the one worker serves one request at a time)."""

    def __init__(self, backend: Foresight, options: dict[str, Any], how: dict[str, str]) -> None:
        self.name = backend.name
        self.privileged = backend.privileged
        self._backend = backend
        self._kw = {k: v for k, v in options.items() if how[k] == "keyword"}
        self._attrs = {k: v for k, v in options.items() if how[k] == "attribute"}

    def reset(self) -> None:
        self._backend.reset()

    async def imagine(self, observation: Any, prompt: str) -> Subgoal:
        imagine: Callable[..., Any] = self._backend.imagine
        before = {k: getattr(self._backend, k) for k in self._attrs}
        try:
            for k, v in self._attrs.items():
                setattr(self._backend, k, v)
            result: Subgoal = await imagine(observation, prompt, **self._kw)
        finally:
            for k, v in before.items():
                setattr(self._backend, k, v)
        return result

    async def close(self) -> None:
        pass


class ForesightService:
    """Serves ``backend`` on a queryable at ``key`` of ``session`` (module docstring).

    ``start()`` declares the queryable and starts the worker; ``stop()`` undeclares it,
    answers what is still queued with ``stopping``, lets the running request finish and
    closes the backend (the service owns it). Thread-safe; never raises from a callback.
    """

    def __init__(
        self,
        session: Any,
        backend: Foresight,
        *,
        key: str = keys.FORESIGHT_IMAGINE,
        queue_size: int = 1,
        imagine_timeout_s: float = DEFAULT_IMAGINE_TIMEOUT_S,
    ) -> None:
        if not isinstance(backend, Foresight):
            raise TypeError(
                f"ForesightService.backend: expected a Foresight, got {type(backend).__name__}"
            )
        if isinstance(queue_size, bool) or not isinstance(queue_size, int) or queue_size < 0:
            raise ValueError(
                f"ForesightService.queue_size: expected an int >= 0, got {queue_size!r}"
            )
        if not (math.isfinite(imagine_timeout_s) and imagine_timeout_s > 0):
            raise ValueError(
                f"ForesightService.imagine_timeout_s: expected seconds > 0, got {imagine_timeout_s!r}"
            )
        self.session = session
        self.backend = backend
        self.key = check_key(key)
        self.queue_size = queue_size
        self.imagine_timeout_s = float(imagine_timeout_s)
        self.stats = ServiceStats()
        # One slot for the request being served, queue_size more waiting.
        self._slots = threading.BoundedSemaphore(queue_size + 1)
        self._jobs: queue.Queue[_Job | None] = queue.Queue()
        self._lock = threading.Lock()
        self._stopping = False
        self._queryable: Any = None
        self._worker: threading.Thread | None = None
        self._options = _option_names(backend)
        self._warm = threading.Event()
        self._warm_error: BaseException | None = None

    # --- lifecycle ------------------------------------------------------------------------
    def start(self, warm_up_timeout_s: float = 600.0) -> None:
        """Start the worker, let it load the backend (its ``async load()``, if it has one,
        e.g. ip2p's weights) so the first request is not the slow one, then answer.
        Raises :class:`ForesightError` if loading fails."""
        if self._worker is not None:
            raise RuntimeError("ForesightService.start: already started")
        self._worker = threading.Thread(target=self._work, name="foresight-worker", daemon=True)
        self._worker.start()
        if not self._warm.wait(warm_up_timeout_s):
            raise ForesightError(
                f"foresight {self.backend.name!r}: not loaded within {warm_up_timeout_s:.0f} s"
            )
        if self._warm_error is not None:
            self.stop()
            raise ForesightError(
                f"foresight {self.backend.name!r}: loading failed: {self._warm_error}"
            ) from self._warm_error
        self._queryable = self.session.declare_queryable(self.key, self._on_query)
        log.info(
            "serving foresight %r on %s (queue %d, imagine timeout %.0f s)",
            self.backend.name,
            self.key,
            self.queue_size,
            self.imagine_timeout_s,
        )

    def stop(self, timeout_s: float = 30.0) -> None:
        """Stop answering; the request being served may finish within ``timeout_s``."""
        with self._lock:
            if self._stopping:
                return
            self._stopping = True
        if self._queryable is not None:
            try:
                self._queryable.undeclare()
            except Exception:  # the session may be closed already
                log.debug("undeclare failed", exc_info=True)
        # Answer what is still waiting, then let the worker finish and close the backend.
        while True:
            try:
                job = self._jobs.get_nowait()
            except queue.Empty:
                break
            if job is not None:
                self._refuse(job.query, job.request.request_id, STOPPING, "the service is stopping")
                self._slots.release()
        self._jobs.put(None)
        if self._worker is not None:
            self._worker.join(timeout_s)
            if self._worker.is_alive():
                log.warning("the foresight worker did not finish within %.0f s", timeout_s)
        log.info("foresight service stopped: %s", self.stats.to_json())

    # --- the queryable's callback (a Zenoh thread) ----------------------------------------
    def _on_query(self, query: Any) -> None:
        t_received = time.monotonic()
        data = b""
        try:
            with self._lock:
                self.stats.received += 1
            payload = query.payload
            data = payload.to_bytes() if payload is not None else b""
            # 1. Validate.
            try:
                request = decode_request(data)
            except PayloadError as e:
                with self._lock:
                    self.stats.malformed += 1
                self._refuse(query, peek_request_id(data), MALFORMED, str(e))
                return
            if self._stopping:
                self._refuse(query, request.request_id, STOPPING, "the service is stopping")
                return
            # 2. Queue, or busy.
            if not self._slots.acquire(blocking=False):
                with self._lock:
                    self.stats.busy += 1
                self._refuse(
                    query,
                    request.request_id,
                    BUSY,
                    f"{self.queue_size + 1} requests are already being served or waiting; "
                    "ask again later",
                )
                return
            self._jobs.put(_Job(query, request, t_received))
        except Exception as e:  # a bug here must not kill Zenoh's thread or the service
            log.exception("foresight request failed in the callback")
            self._refuse(query, peek_request_id(data), FAILED, f"{type(e).__name__}: {e}")

    def _refuse(self, query: Any, request_id: int, code: str, message: str) -> None:
        log.warning("request %d refused: %s: %s", request_id, code, message)
        try:
            query.reply_err(encode_error(request_id, code, message))
        except Exception:  # the querier may be gone
            log.debug("error reply failed", exc_info=True)
        finally:
            _drop(query)

    # --- the worker -----------------------------------------------------------------------
    def _work(self) -> None:
        loop = asyncio.new_event_loop()
        try:
            load = getattr(self.backend, "load", None)
            if load is not None and inspect.iscoroutinefunction(load):
                t0 = time.monotonic()
                try:
                    loop.run_until_complete(load())
                    log.info(
                        "loaded foresight %r in %.1f s", self.backend.name, time.monotonic() - t0
                    )
                except Exception as e:
                    self._warm_error = e
            self._warm.set()
            while True:
                job = self._jobs.get()
                if job is None:
                    break
                try:
                    self._serve(loop, job)
                finally:
                    self._slots.release()
        finally:
            try:
                loop.run_until_complete(self.backend.close())
            except Exception:
                log.warning("closing foresight %r failed", self.backend.name, exc_info=True)
            loop.close()

    def _serve(self, loop: asyncio.AbstractEventLoop, job: _Job) -> None:
        req, query = job.request, job.query
        queued_s = time.monotonic() - job.t_received
        frame = req.observation.frame
        what = f"request {req.request_id} ({frame.intrinsics.width}x{frame.intrinsics.height}, "
        what += f"{len(req.observation.aux_frames)} aux, prompt {req.prompt[:40]!r})"
        # 1. Stale: the client has given up.
        if req.timeout_s is not None and queued_s > req.timeout_s:
            with self._lock:
                self.stats.expired += 1
            self._refuse(
                query,
                req.request_id,
                EXPIRED,
                f"queued {queued_s:.1f} s, longer than its timeout_s {req.timeout_s:g}",
            )
            return
        # 2. Per-request options the backend takes.
        options = {k: v for k, v in (("steps", req.steps), ("seed", req.seed)) if v is not None}
        refused = sorted(k for k in options if k not in self._options)
        if refused:
            with self._lock:
                self.stats.unsupported += 1
            self._refuse(
                query,
                req.request_id,
                UNSUPPORTED,
                f"foresight {self.backend.name!r} takes no per-request {refused[0]!r}",
            )
            return
        backend: Foresight = self.backend
        if options:
            backend = _WithOptions(self.backend, options, self._options)
        timeout_s = min(self.imagine_timeout_s, req.timeout_s or math.inf)
        # 3. Imagine, on this thread's own loop.
        t0 = time.monotonic()
        try:
            subgoal = loop.run_until_complete(
                imagine_checked(backend, req.observation, req.prompt, timeout_s)
            )
            service_s = time.monotonic() - t0
            info = dict(subgoal.info)
            info.update(service_s=service_s, queued_s=queued_s)
            subgoal = Subgoal(subgoal.rgb, subgoal.stamp_s, subgoal.source, info)
            payload = encode_reply(req.request_id, subgoal)
        except (ForesightError, PayloadError) as e:
            with self._lock:
                self.stats.failed += 1
            log.error("%s failed after %.3f s: %s", what, time.monotonic() - t0, e)
            self._refuse(query, req.request_id, FAILED, str(e))
            return
        except Exception as e:  # a backend bug: report it, keep serving
            with self._lock:
                self.stats.failed += 1
            log.exception("%s failed", what)
            self._refuse(query, req.request_id, FAILED, f"{type(e).__name__}: {e}")
            return
        # 4. Reply.
        try:
            query.reply(self.key, payload)
        except Exception as e:
            log.warning("%s: reply failed: %s", what, e)
        finally:
            _drop(query)
        with self._lock:
            self.stats.served += 1
            self.stats.latencies_s.append(service_s)
        log.info("%s served in %.3f s (queued %.3f s)", what, service_s, queued_s)


def _drop(query: Any) -> None:
    """Finalise a query (its querier stops waiting); Python's finaliser may come late."""
    with contextlib.suppress(Exception):  # already dropped
        query.drop()


def _option_names(backend: Foresight) -> dict[str, str]:
    """How the backend takes per-request ``steps``/``seed``: ``"keyword"`` (its
    ``imagine`` takes them), ``"attribute"`` (it has an int attribute of that name, as
    ``ip2p`` does), or not at all (left out)."""
    try:
        params = list(inspect.signature(backend.imagine).parameters.values())
    except (TypeError, ValueError):
        params = []
    var_kw = any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params)
    named = {
        p.name
        for p in params
        if p.kind in (inspect.Parameter.KEYWORD_ONLY, inspect.Parameter.POSITIONAL_OR_KEYWORD)
    }
    how: dict[str, str] = {}
    for name in ("steps", "seed"):
        if var_kw or name in named:
            how[name] = "keyword"
        elif isinstance(getattr(backend, name, None), int):
            how[name] = "attribute"
    return how


def serve(
    settings: ZenohSettings,
    backend: Foresight,
    *,
    key: str = keys.FORESIGHT_IMAGINE,
    queue_size: int = 1,
    imagine_timeout_s: float = DEFAULT_IMAGINE_TIMEOUT_S,
    stop: threading.Event | None = None,
    out: TextIO | None = None,
) -> int:
    """Serve ``backend`` until Ctrl-C, SIGTERM or ``stop`` is set; returns the exit status.

    1. Open the Zenoh session (``settings``: listen and/or connect endpoints, TLS entries).
    2. Start the :class:`ForesightService` and print ``READY foresight NAME on KEY (...)``
       to ``out`` (stdout): a supervisor may send requests from then on.
    3. Wait; on a signal stop cleanly: stop answering, finish the running request, close
       the backend and the session.
    """
    from i2s_flight.link.config import open_session

    stop = stop or threading.Event()
    out = out or sys.stdout
    try:
        session = open_session(settings)
    except Exception as e:  # e.g. the port is taken, a TLS file is missing
        log.error("cannot open a Zenoh session with %s: %s", settings, e)
        return 1
    restore = _on_signals(stop)
    service = ForesightService(
        session, backend, key=key, queue_size=queue_size, imagine_timeout_s=imagine_timeout_s
    )
    try:
        try:
            service.start()
        except ForesightError as e:
            log.error("%s", e)
            return 1
        where = ", ".join(
            [f"listen {e}" for e in settings.listen] + [f"connect {e}" for e in settings.connect]
        )
        print(f"READY foresight {backend.name} on {key} ({where})", file=out, flush=True)
        while not stop.wait(0.2):
            pass
        log.info("stopping the foresight service")
    finally:
        restore()
        service.stop()
        session.close()
    return 0


def _on_signals(stop: threading.Event) -> Callable[[], None]:
    """SIGINT and SIGTERM set ``stop`` (main thread only); returns what restores them."""
    if threading.current_thread() is not threading.main_thread():
        return lambda: None
    sigs = (signal.SIGINT, signal.SIGTERM)
    before = {s: signal.getsignal(s) for s in sigs}

    def handler(signum: int, _frame: Any) -> None:
        log.info("signal %s: stopping", signal.Signals(signum).name)
        stop.set()

    for s in sigs:
        signal.signal(s, handler)

    def restore() -> None:
        for s, h in before.items():
            signal.signal(s, h)

    return restore
