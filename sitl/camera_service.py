"""The simulated camera on Zenoh: a frame publisher and a render-at-pose queryable.

- :class:`CameraPublisher` puts :func:`~i2s_flight.link.codec.encode_frame` payloads on
  ``keys.camera(vehicle, camera)``.
- :class:`RenderQueryable` answers on ``keys.render(vehicle, camera)``: the request is an
  :func:`~i2s_flight.link.codec.encode_pose` of the camera pose (parent ``ned``, child
  ``camera``), the reply an encoded frame of the view from there, stamped with the sim
  clock and carrying that pose and the depth. A request it cannot serve gets an error
  reply naming the reason; the callback never raises.
- :func:`request_render` is the client side.
"""

from __future__ import annotations

import itertools
import logging
from collections.abc import Callable
from typing import Any

import numpy as np
import zenoh

from i2s_flight.link import keys
from i2s_flight.link.codec import PayloadError, decode_frame, decode_pose, encode_frame, encode_pose
from i2s_flight.types import Frame
from sitl.camera import CameraRenderer, CameraSpec, T_from_pose, pose_from_T

log = logging.getLogger(__name__)


class RenderError(RuntimeError):
    """The render queryable refused a request (its message says why)."""


class CameraPublisher:
    """Publishes frames of one camera. ``block_when_congested`` keeps every frame (lockstep
    simulation); pass False to drop frames a slow subscriber cannot take."""

    def __init__(
        self, session: Any, vehicle: str, spec: CameraSpec, *, block_when_congested: bool = True
    ) -> None:
        self.key = keys.camera(vehicle, spec.name)
        self.spec = spec
        cc = zenoh.CongestionControl.BLOCK if block_when_congested else zenoh.CongestionControl.DROP
        self._pub = session.declare_publisher(self.key, congestion_control=cc, express=True)
        self.published = 0

    def publish(self, frame: Frame) -> None:
        K = frame.intrinsics
        if (K.width, K.height) != (self.spec.width, self.spec.height):
            raise ValueError(
                f"CameraPublisher[{self.key}]: frame is {K.width}x{K.height}, "
                f"camera {self.spec.name!r} is {self.spec.width}x{self.spec.height}"
            )
        self._pub.put(encode_frame(frame))
        self.published += 1

    def close(self) -> None:
        self._pub.undeclare()


class RenderQueryable:
    """Renders the view at a requested camera pose, for whoever asks (privileged, sim only).

    ``clock`` returns the current sim time (s); it is called from Zenoh's thread.
    """

    def __init__(
        self,
        session: Any,
        vehicle: str,
        renderer: CameraRenderer,
        clock: Callable[[], float],
        *,
        with_depth: bool = True,
    ) -> None:
        self.key = keys.render(vehicle, renderer.spec.name)
        self._renderer = renderer
        self._clock = clock
        self._with_depth = with_depth
        self._index = itertools.count()
        self.served = 0
        self.refused = 0
        self._queryable = session.declare_queryable(self.key, self._on_query, complete=True)

    def _reply_frame(self, payload: bytes) -> bytes:
        pose = decode_pose(payload)
        if (pose.parent, pose.child) != ("ned", "camera"):
            raise PayloadError(
                f"render request: pose must be parent 'ned', child 'camera', got {pose.parent!r} -> {pose.child!r}"
            )
        T = T_from_pose(pose)
        rgb, depth = self._renderer.render(T)
        frame = Frame(
            rgb=rgb,
            stamp_s=float(self._clock()),
            intrinsics=self._renderer.intrinsics,
            index=next(self._index),
            pose_true=pose,
            depth_m=depth if self._with_depth else None,
        )
        return encode_frame(frame)

    def _on_query(self, query: Any) -> None:
        try:
            payload = query.payload
            if payload is None:
                raise PayloadError(
                    "render request: empty payload; expected encode_pose(Pose(ned -> camera))"
                )
            reply = self._reply_frame(payload.to_bytes())
        except Exception as e:  # a bad request must never kill Zenoh's callback thread
            self.refused += 1
            try:
                query.reply_err(f"{type(e).__name__}: {e}".encode())
            except Exception:
                log.exception("render queryable %s: could not send the error reply", self.key)
            return
        try:
            query.reply(query.key_expr, reply)
            self.served += 1
        except Exception:
            log.exception("render queryable %s: could not send the reply", self.key)

    def close(self) -> None:
        self._queryable.undeclare()


def request_render(
    session: Any, vehicle: str, camera: str, T_ned_cam: np.ndarray, timeout_s: float = 2.0
) -> Frame:
    """Ask the simulator for the view of ``camera`` at ``T_ned_cam``.

    Raises :class:`RenderError` if the queryable refused, ``TimeoutError`` if nobody
    answered within ``timeout_s``, :class:`PayloadError` if the reply is malformed.
    """
    key = keys.render(vehicle, camera)
    request = encode_pose(pose_from_T(T_ned_cam))
    for reply in session.get(key, payload=request, timeout=timeout_s):
        ok = reply.ok
        if ok is not None:
            return decode_frame(ok.payload.to_bytes())
        raise RenderError(f"render on {key} refused: {reply.err.payload.to_string()}")
    raise TimeoutError(
        f"render on {key}: no reply within {timeout_s} s (is the simulator running?)"
    )
