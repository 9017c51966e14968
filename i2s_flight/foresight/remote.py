"""``remote``: subgoals from a foresight service over Zenoh (``i2s-flight foresight serve``).

The heavy model runs on another machine (a GPU box on the ground, or the companion
computer's own service); the vehicle sends each observation as a query and gets the
subgoal back (:mod:`i2s_flight.foresight.protocol`). In a mission::

    foresight:
      backend: remote
      options: {endpoint: "tcp/192.168.1.10:7450", key: i2s/foresight/imagine,
                request_timeout_s: 20, tls: {root_ca_certificate: /etc/i2s/ca.pem}}

(without ``endpoint``/``connect``/``listen`` the mission's own Zenoh session is used).

The rules, on top of the Foresight contract (:mod:`i2s_flight.foresight.base`):

1. ``imagine()`` never blocks the event loop: the query goes out from a worker thread and
   Zenoh's callbacks come back through ``loop.call_soon_threadsafe``.
2. Every request has a deadline (``timeout_s``, sent along so the service drops it when
   the client has given up). Past it: :class:`ForesightTimeout`.
3. Nobody answering (no service yet, a service restarting, a killed one) is retried
   until the deadline, every 0.1 s; after ``reconnect_after_s`` without an answer the
   session is re-opened (at most ``retries`` times per request). ``busy`` is retried too.
4. Any other error reply of the service is a :class:`ForesightError` quoting it; so is a
   reply that is malformed, for another request, or not the size of the observation.
5. A cancelled ``imagine()`` leaves the backend usable: a late reply is dropped.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import random
import threading
import time
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from i2s_flight.foresight.base import (
    ForesightError,
    ForesightTimeout,
    Observation,
    Subgoal,
    check_subgoal,
)
from i2s_flight.foresight.protocol import (
    BUSY,
    MAX_TIMEOUT_S,
    ErrorReply,
    ImagineRequest,
    decode_reply,
    encode_request,
    is_reply,
)
from i2s_flight.foresight.service import check_key
from i2s_flight.link import keys
from i2s_flight.link.codec import PayloadError
from i2s_flight.link.config import ZenohSettings, open_session
from i2s_flight.link.security import tls_entries
from i2s_flight.types import Frame

log = logging.getLogger(__name__)

#: Where ``i2s-flight foresight serve`` listens by default.
DEFAULT_FORESIGHT_ENDPOINT = "tcp/127.0.0.1:7450"
RETRY_PAUSE_S = 0.1
_BUSY_PAUSE_S = (0.05, 0.5)
_TIMEOUT_TEXT = "Timeout"  # what Zenoh's own error reply says when a query times out


# ---------------------------------------------------------------------------- settings


def zenoh_settings(
    endpoint: str | None = None,
    *,
    listen: Iterable[str] = (),
    connect: Iterable[str] = (),
    mode: str = "peer",
    tls: Mapping[str, Any] | str | Path | None = None,
    extra: Mapping[str, Any] | None = None,
    insecure: bool = False,
) -> ZenohSettings:
    """Zenoh settings from mission options or command-line flags: ``endpoint`` is one more
    ``connect`` endpoint; ``tls`` see :func:`~i2s_flight.link.security.tls_entries`;
    ``extra`` raw config entries; ``insecure`` see :class:`ZenohSettings`.
    Every entry is checked against Zenoh's config schema here (the error names it)."""
    import json

    import zenoh

    connect = (*(str(e) for e in connect), *((endpoint,) if endpoint else ()))
    entries = {**dict(extra or {}), **tls_entries(tls)}
    config = zenoh.Config()
    for k, v in entries.items():
        try:
            config.insert_json5(k, json.dumps(v))
        except Exception as e:
            raise ValueError(f"Zenoh config entry {k!r} = {v!r}: {e}") from None
    return ZenohSettings(
        mode=mode, listen=tuple(listen), connect=connect, extra=entries, insecure=insecure
    )


# ---------------------------------------------------------------------------- the backend


@dataclass
class RemoteStats:
    """What the backend did: queries sent, subgoals received, session re-opens, and the
    last 1000 round trips (seconds, request sent to subgoal decoded)."""

    queries: int = 0
    subgoals: int = 0
    no_answer: int = 0
    busy: int = 0
    reconnects: int = 0
    timeouts: int = 0
    round_trips_s: deque[float] = field(default_factory=lambda: deque(maxlen=1000))


class RemoteForesight:
    """A Foresight answered by a foresight service over Zenoh (module docstring).

    Give one of ``endpoint`` (connect there; default :data:`DEFAULT_FORESIGHT_ENDPOINT`),
    ``settings`` (a :class:`ZenohSettings`) or ``session`` (a Zenoh session to share: it is
    never re-opened nor closed here). ``key``: the service's queryable. ``timeout_s``: the
    deadline of one subgoal. ``retries``: session re-opens per request when nobody answers
    for ``reconnect_after_s``. ``steps``/``seed``: per-request overrides for the served
    model. ``send_pose``: send the privileged ``pose_true`` (only to serve the oracle).
    """

    name = "remote"

    def __init__(
        self,
        endpoint: str | None = None,
        *,
        settings: ZenohSettings | None = None,
        session: Any = None,
        key: str = keys.FORESIGHT_IMAGINE,
        timeout_s: float = 30.0,
        retries: int = 3,
        reconnect_after_s: float = 2.0,
        steps: int | None = None,
        seed: int | None = None,
        send_pose: bool = False,
        mode: str = "peer",
        tls: Mapping[str, Any] | str | Path | None = None,
    ) -> None:
        given = [
            n
            for n, v in (("endpoint", endpoint), ("settings", settings), ("session", session))
            if v is not None
        ]
        if len(given) > 1:
            raise ValueError(
                f"RemoteForesight: give one of endpoint, settings, session; got {', '.join(given)}"
            )
        for name, value in (("timeout_s", timeout_s), ("reconnect_after_s", reconnect_after_s)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"RemoteForesight.{name}: expected seconds > 0, got {value!r}")
        if isinstance(retries, bool) or not isinstance(retries, int) or retries < 0:
            raise ValueError(f"RemoteForesight.retries: expected an int >= 0, got {retries!r}")
        self.key = check_key(key)
        self.timeout_s = float(timeout_s)
        self.retries = retries
        self.reconnect_after_s = float(reconnect_after_s)
        self.steps, self.seed = steps, seed
        self.send_pose = bool(send_pose)
        self.privileged = self.send_pose
        if session is None and settings is None:
            settings = zenoh_settings(endpoint or DEFAULT_FORESIGHT_ENDPOINT, mode=mode, tls=tls)
        self.settings = settings
        self._session = session
        self._own_session = session is None
        self._session_lock = threading.Lock()
        self._opened_at = time.monotonic()
        self._silent_since: float | None = None  # first unanswered query since an answer
        self._next_id = random.getrandbits(48) + 1
        self._closed = False
        self.stats = RemoteStats()

    @property
    def where(self) -> str:
        """Where the queries go, for messages."""
        if self.settings is None:
            return f"{self.key} (shared session)"
        eps = [*self.settings.connect, *(f"listen {e}" for e in self.settings.listen)]
        return f"{self.key} via {', '.join(eps) or 'scouting'}"

    def reset(self) -> None:
        """Nothing to forget here; the served model keeps no episode state across queries."""

    # --- sessions (worker threads) --------------------------------------------------------
    def _open_blocking(self, reopen: bool) -> Any:
        with self._session_lock:
            if self._closed:
                raise ForesightError("remote: the backend is closed")
            if reopen and self._own_session and self._session is not None:
                old, self._session = self._session, None
                try:
                    old.close()
                except Exception:
                    log.debug("closing the old session failed", exc_info=True)
            if self._session is None:
                assert self.settings is not None
                self._session = open_session(self.settings)
                self._opened_at = time.monotonic()
            return self._session

    async def _ensure_session(self, reopen: bool = False) -> Any:
        return await asyncio.to_thread(self._open_blocking, reopen)

    # --- one query ------------------------------------------------------------------------
    async def _ask(self, session: Any, payload: bytes, timeout_s: float) -> tuple[str, bytes]:
        """Send one query; ``("ok", payload)``, ``("err", payload)``, or ``("none", b"")``
        when it ended with no reply (nobody serves the key)."""
        import zenoh

        loop = asyncio.get_running_loop()
        done: asyncio.Future[tuple[str, bytes]] = loop.create_future()

        def settle(result: tuple[str, bytes]) -> None:
            if not done.done():  # first reply wins; a late one after a cancel is dropped
                done.set_result(result)

        def post(result: tuple[str, bytes]) -> None:
            with contextlib.suppress(RuntimeError):  # a closed loop: nobody waits any more
                loop.call_soon_threadsafe(settle, result)

        def on_reply(reply: Any) -> None:
            try:
                ok = reply.ok
                if ok is not None:
                    post(("ok", ok.payload.to_bytes()))
                else:
                    post(("err", reply.err.payload.to_bytes()))
            except Exception as e:
                post(("err", f"unreadable reply: {e}".encode()))

        def on_end() -> None:
            post(("none", b""))

        handler = zenoh.handlers.Callback(on_reply, on_end)
        await asyncio.to_thread(session.get, self.key, handler, payload=payload, timeout=timeout_s)
        try:
            # Zenoh ends the query by its timeout at the latest; a margin for its threads.
            return await asyncio.wait_for(done, timeout_s + 1.0)
        except TimeoutError:
            return ("err", _TIMEOUT_TEXT.encode())

    # --- the protocol ---------------------------------------------------------------------
    async def imagine(self, observation: Observation, prompt: str) -> Subgoal:
        """Ask the service for the subgoal from ``observation`` (see the module's rules)."""
        if self._closed:
            raise ForesightError("remote: the backend is closed")
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        deadline = t0 + self.timeout_s
        request_id = self._next_id
        self._next_id = (self._next_id + 1) % 2**64 or 1
        obs = observation if self.send_pose else _without_pose(observation)
        queries = reconnects = 0
        while True:
            left = deadline - loop.time()
            if left <= 0.01:
                self.stats.timeouts += 1
                raise ForesightTimeout(
                    f"remote: no subgoal from {self.where} within {self.timeout_s:g} s "
                    f"({queries} queries, {reconnects} reconnects); is `i2s-flight foresight "
                    "serve` running there?"
                )
            # 1. The session (re-opened after a silence, at most `retries` times).
            silent = self._silent_since
            reopen = (
                self._own_session
                and silent is not None
                and reconnects < self.retries
                and time.monotonic() - max(silent, self._opened_at) > self.reconnect_after_s
            )
            try:
                session = await self._ensure_session(reopen)
            except ForesightError:
                raise
            except Exception as e:  # e.g. client mode and no router yet
                log.debug("remote: cannot open a session with %s: %s", self.settings, e)
                self._silent_since = self._silent_since or time.monotonic()
                await asyncio.sleep(min(RETRY_PAUSE_S, max(0.0, deadline - loop.time())))
                continue
            if reopen:
                reconnects += 1
                self.stats.reconnects += 1
                log.info("remote: no answer from %s for a while: session re-opened", self.where)
            # 2. The query, with what is left of the deadline.
            request = ImagineRequest(
                request_id,
                obs,
                prompt,
                steps=self.steps,
                seed=self.seed,
                timeout_s=min(left, MAX_TIMEOUT_S),
            )
            try:
                payload = encode_request(request)
            except PayloadError as e:
                raise ForesightError(f"remote: cannot send this request: {e}") from e
            queries += 1
            self.stats.queries += 1
            t_sent = loop.time()
            kind, data = await self._ask(session, payload, left)
            # 3. What came back.
            if kind == "none":
                self.stats.no_answer += 1
                self._silent_since = self._silent_since or time.monotonic()
                await asyncio.sleep(min(RETRY_PAUSE_S, max(0.0, deadline - loop.time())))
                continue
            self._silent_since = None
            if kind == "err" and not is_reply(data):
                text = data.decode("utf-8", errors="replace")
                if text == _TIMEOUT_TEXT:
                    self.stats.timeouts += 1
                    raise ForesightTimeout(
                        f"remote: {self.where} did not answer request {request_id} within "
                        f"{left:.1f} s (the model is slower than timeout_s {self.timeout_s:g})"
                    )
                raise ForesightError(f"remote: {self.where}: Zenoh error reply: {text[:200]}")
            try:
                reply = decode_reply(data)
            except PayloadError as e:
                raise ForesightError(f"remote: malformed reply from {self.where}: {e}") from e
            if isinstance(reply, ErrorReply):
                if reply.code == BUSY:
                    self.stats.busy += 1
                    pause = random.uniform(*_BUSY_PAUSE_S)
                    await asyncio.sleep(min(pause, max(0.0, deadline - loop.time())))
                    continue
                raise ForesightError(
                    f"remote: {self.where} refused request {request_id}: {reply.code}: "
                    f"{reply.message}"
                )
            if reply.request_id != request_id:
                raise ForesightError(
                    f"remote: {self.where} answered request {reply.request_id}, expected "
                    f"{request_id}"
                )
            round_trip_s = loop.time() - t_sent
            self.stats.subgoals += 1
            self.stats.round_trips_s.append(round_trip_s)
            got = reply.subgoal
            info = dict(got.info)
            info.update(
                remote_key=self.key,
                request_id=request_id,
                round_trip_s=round_trip_s,
                latency_s=loop.time() - t0,
                queries=queries,
            )
            subgoal = Subgoal(
                rgb=got.rgb,
                stamp_s=observation.frame.stamp_s,
                source=f"remote:{got.source}",
                info=info,
            )
            return check_subgoal(self.name, subgoal, observation)

    async def close(self) -> None:
        """Close the session this backend opened (a shared one is left open)."""
        self._closed = True

        def close_blocking() -> None:
            with self._session_lock:
                session, self._session = self._session, None
            if session is not None and self._own_session:
                session.close()

        await asyncio.to_thread(close_blocking)


def _without_pose(observation: Observation) -> Observation:
    """The observation without the privileged ``pose_true`` (and depth) of its frames."""

    def strip(f: Frame) -> Frame:
        if f.pose_true is None and f.depth_m is None:
            return f
        return Frame(f.rgb, f.stamp_s, f.intrinsics, f.index)

    return Observation(strip(observation.frame), tuple(strip(f) for f in observation.aux_frames))
