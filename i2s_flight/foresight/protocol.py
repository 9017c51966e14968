"""The foresight service's wire format: imagine requests and their replies (no Zenoh here).

A client (:mod:`i2s_flight.foresight.remote`) sends a request as the payload of a query on
the service's key (``i2s/foresight/imagine`` by default); the service
(:mod:`i2s_flight.foresight.service`) answers with one reply: a subgoal, or an error (sent
as a Zenoh error reply). All integers little-endian.

Request (:func:`encode_request` / :func:`decode_request`)::

    magic "I2SQ" | version u8 = 1 | n_aux u8 (0..4) | reserved u16 = 0
    request_id u64 | prompt_len u16 (1..512) | options_len u16 (0..1024)
    prompt: prompt_len bytes of UTF-8
    options: options_len bytes of a JSON object, every key optional:
        {"steps": int 1..1000, "seed": int 0..2^63-1, "timeout_s": number in (0, 3600]}
    then 1 + n_aux times: frame_len u32 | a frame of i2s_flight.link.codec (uint8 RGB,
        at most 1024 x 1024, no depth): the observation's frame, then its aux views

Reply (:func:`encode_reply` / :func:`encode_error`; :func:`decode_reply` reads both)::

    magic "I2SR" | version u8 = 1 | status u8 (0 ok, 1 error) | reserved u16 = 0
    request_id u64 (0 when the request was unreadable)
    ok:    width u32 | height u32 | stamp_s f64 | source str8 | info_len u32 (<= 64 KiB)
           info: a JSON object | rgb: height x width x 3 u8, row-major
    error: code str8 | message_len u16 (<= 2048) | message: UTF-8

``str8`` is a u8 length and that many ASCII bytes of ``[A-Za-z0-9_-]``. Error codes:
:data:`MALFORMED` (the request failed these checks), :data:`BUSY` (the work queue is full;
ask again later), :data:`EXPIRED` (it waited longer than its ``timeout_s``),
:data:`FAILED` (the backend raised), :data:`UNSUPPORTED` (the backend takes no per-request
``steps``/``seed``), :data:`STOPPING` (the service is shutting down).

Every payload must be exactly as long as its header implies. A decoder raises only
:class:`~i2s_flight.link.codec.PayloadError`, whose message names the field, the value
and what was expected, e.g. ``request.prompt: 600 bytes of UTF-8, the limit is 512``.

Where the parts are: limits, error codes and field codecs in
:mod:`~i2s_flight.foresight.protocol_fields`, the request in
:mod:`~i2s_flight.foresight.protocol_request`, the replies in
:mod:`~i2s_flight.foresight.protocol_reply`; this module re-exports them.
"""

from __future__ import annotations

from i2s_flight.foresight.protocol_fields import (
    BUSY,
    ERROR_CODES,
    EXPIRED,
    FAILED,
    MALFORMED,
    MAX_AUX_VIEWS,
    MAX_INFO_BYTES,
    MAX_MESSAGE_BYTES,
    MAX_OPTIONS_BYTES,
    MAX_PROMPT_BYTES,
    MAX_REQUEST_BYTES,
    MAX_SIDE,
    MAX_STEPS,
    MAX_TIMEOUT_S,
    REPLY_MAGIC,
    REQUEST_MAGIC,
    STOPPING,
    UNSUPPORTED,
    VERSION,
    jsonable,
)
from i2s_flight.foresight.protocol_reply import (
    ErrorReply,
    ImagineReply,
    decode_reply,
    encode_error,
    encode_reply,
    is_reply,
)
from i2s_flight.foresight.protocol_request import (
    ImagineRequest,
    decode_request,
    encode_request,
    peek_request_id,
)

# The protocol's public names, wherever they live; callers import them from here.
__all__ = [
    "BUSY",
    "ERROR_CODES",
    "EXPIRED",
    "ErrorReply",
    "FAILED",
    "ImagineReply",
    "ImagineRequest",
    "MALFORMED",
    "MAX_AUX_VIEWS",
    "MAX_INFO_BYTES",
    "MAX_MESSAGE_BYTES",
    "MAX_OPTIONS_BYTES",
    "MAX_PROMPT_BYTES",
    "MAX_REQUEST_BYTES",
    "MAX_SIDE",
    "MAX_STEPS",
    "MAX_TIMEOUT_S",
    "REPLY_MAGIC",
    "REQUEST_MAGIC",
    "STOPPING",
    "UNSUPPORTED",
    "VERSION",
    "decode_reply",
    "decode_request",
    "encode_error",
    "encode_reply",
    "encode_request",
    "is_reply",
    "jsonable",
    "peek_request_id",
]
