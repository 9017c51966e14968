"""``zenoh``: frames published on Zenoh (the SITL shim's camera, or a drone-side publisher).

Subscribes to ``keys.camera(vehicle, camera)`` and decodes each payload with
:func:`~i2s_flight.link.codec.decode_frame` in Zenoh's callback thread; good frames are
handed to the event loop with ``loop.call_soon_threadsafe`` (latest-frame semantics, see
:mod:`i2s_flight.camera.base`). A payload that does not decode, or a frame whose K is
not the expected one, is counted (``stats().decode_errors`` / ``read_errors``) and logged
with the codec's reason; it never reaches the app and never kills the subscriber.

Lockstep: with ``lockstep=True``, :meth:`ZenohCamera.done` acknowledges a frame on
``keys.lockstep_ack(vehicle)`` (the frame index as ASCII), which is what a lockstep
simulator waits for before it steps on.
"""

from __future__ import annotations

import asyncio
import contextlib
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from i2s_flight.camera.base import BufferedCamera, CameraError
from i2s_flight.link import keys
from i2s_flight.link.codec import PayloadError, decode_frame
from i2s_flight.link.config import DEFAULT_SIM_ENDPOINT, ZenohSettings, open_session
from i2s_flight.types import Frame, Intrinsics


class ZenohCamera(BufferedCamera):
    """The camera stream ``i2s/<vehicle>/camera/<camera>`` over Zenoh.

    ``session``: an open Zenoh session to share (it stays open on :meth:`close`); without
    one, the camera opens its own from ``settings`` (default: connect to ``endpoint``).
    ``intrinsics``: the K the mission expects; frames carrying another K are rejected
    (counted, logged). ``lockstep``: acknowledge frames in :meth:`done`.
    """

    name = "zenoh"

    def __init__(
        self,
        *,
        vehicle: str = "uav0",
        camera: str = "front",
        session: Any = None,
        endpoint: str = DEFAULT_SIM_ENDPOINT,
        settings: ZenohSettings | None = None,
        intrinsics: Intrinsics | None = None,
        lockstep: bool = False,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(clock=clock)
        self.key = keys.camera(vehicle, camera)
        self.ack_key = keys.lockstep_ack(vehicle)
        self.name = f"zenoh:{self.key}"
        self._session = session
        self._own_session = session is None
        self._settings = settings or ZenohSettings.client(endpoint)
        self._expected_K = intrinsics
        self._lockstep = lockstep
        self._subscriber: Any = None
        self._ack_pub: Any = None

    async def _open(self) -> None:
        if self._session is None:
            try:
                self._session = await asyncio.to_thread(open_session, self._settings)
            except Exception as e:
                raise CameraError(
                    f"camera {self.name!r}: cannot open a Zenoh session with "
                    f"{self._settings}: {type(e).__name__}: {e}"
                ) from e
        try:
            # Declaring blocks (it tells the network): in a thread, like opening the session.
            await asyncio.to_thread(self._declare, self._session)
        except Exception as e:
            await self._close()
            raise CameraError(
                f"camera {self.name!r}: cannot subscribe to {self.key}: {type(e).__name__}: {e}"
            ) from e

    def _declare(self, session: Any) -> None:
        self._subscriber = session.declare_subscriber(self.key, self._on_sample)
        if self._lockstep:
            self._ack_pub = session.declare_publisher(self.ack_key)

    async def _close(self) -> None:
        parts = [p for p in (self._subscriber, self._ack_pub) if p is not None]
        self._subscriber = self._ack_pub = None
        if parts:
            await asyncio.to_thread(_undeclare, parts)
        if self._own_session and self._session is not None:
            session, self._session = self._session, None
            await asyncio.to_thread(session.close)

    @property
    def lockstep(self) -> bool:
        """Frames are acknowledged (a lockstep simulator waits for each)."""
        return self._lockstep

    def done(self, frame: Frame) -> None:
        """In lockstep, acknowledge ``frame.index`` so the simulator steps on."""
        if self._ack_pub is not None:
            self._ack_pub.put(str(int(frame.index)).encode("ascii"))

    # --- Zenoh's callback thread --------------------------------------------------------
    def _on_sample(self, sample: Any) -> None:
        received_s = self._clock()
        try:
            payload = sample.payload.to_bytes()
            frame = decode_frame(payload)
        except PayloadError as e:
            self._record_error("decode", f"payload on {self.key} is not a frame: {e}")
            return
        except Exception as e:  # never let anything escape into Zenoh's thread
            self._record_error("decode", f"payload on {self.key}: {type(e).__name__}: {e}")
            return
        problem = self._check_intrinsics(frame.intrinsics)
        if problem:
            self._record_error("read", f"frame {frame.index} on {self.key}: {problem}")
            return
        self._push_threadsafe(frame, received_s)

    def _check_intrinsics(self, K: Intrinsics) -> str:
        want = self._expected_K
        if want is None:
            return ""
        got_v = np.array(K.as_list())
        want_v = np.array(want.as_list())
        if np.allclose(got_v, want_v, rtol=1e-6, atol=1e-6):
            return ""
        return (
            f"intrinsics {K} differ from the expected {want} "
            "(the mission's camera settings do not match the stream)"
        )


def _undeclare(parts: list[Any]) -> None:
    for part in parts:
        # A session that died first must not mask the caller's error.
        with contextlib.suppress(Exception):
            part.undeclare()
