"""Target ``foresight``: payloads of the foresight service's protocol.

The service decodes each query's payload with
:func:`~i2s_flight.foresight.protocol.decode_request` (and answers MALFORMED with the
error's message, the request id from ``peek_request_id``); the remote client decodes the
answer with ``decode_reply``. The same bytes go to both.

Property: a valid request/reply (a request re-encodes to the same bytes, its options in
range, frames uint8 RGB within 1024 x 1024) or :class:`~i2s_flight.link.codec.PayloadError`
with a message; ``peek_request_id`` never raises.
"""

from __future__ import annotations

import numpy as np

from fuzz.targets import PropertyViolation
from i2s_flight.foresight.protocol import (
    MAX_SIDE,
    ImagineReply,
    decode_reply,
    decode_request,
    encode_request,
    peek_request_id,
)
from i2s_flight.link.codec import PayloadError


def _request(data: bytes) -> None:
    request = decode_request(data)
    for f in (request.observation.frame, *request.observation.aux_frames):
        h, w = f.rgb.shape[:2]
        if f.rgb.dtype != np.uint8 or not (1 <= w <= MAX_SIDE and 1 <= h <= MAX_SIDE):
            raise PropertyViolation(f"request frame {f.rgb.dtype} {f.rgb.shape}")
    # Options re-encode sorted and compact: compare the decoded requests, not the bytes.
    again = decode_request(encode_request(request))
    if (again.request_id, again.prompt, again.options()) != (
        request.request_id,
        request.prompt,
        request.options(),
    ):
        raise PropertyViolation(f"request round trip changed it: {request} -> {again}")


def _reply(data: bytes) -> None:
    reply = decode_reply(data)
    if isinstance(reply, ImagineReply) and reply.subgoal.rgb.dtype != np.uint8:
        raise PropertyViolation(f"reply rgb {reply.subgoal.rgb.dtype}")


def check(data: bytes) -> None:
    request_id = peek_request_id(data)
    if not 0 <= request_id < 2**64:
        raise PropertyViolation(f"peek_request_id: {request_id}")
    for decode in (_request, _reply):
        try:
            decode(data)
        except PayloadError as e:
            if not str(e):
                raise PropertyViolation(f"{decode.__name__}: PayloadError without a message") from e
