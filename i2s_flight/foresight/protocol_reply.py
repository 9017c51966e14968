"""The foresight protocol's replies: :class:`ImagineReply`, :class:`ErrorReply` and
their codec."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from i2s_flight.foresight.base import Subgoal
from i2s_flight.foresight.protocol_fields import (
    _OK_HEAD,
    _REPLY_HEAD,
    _STATUS_ERROR,
    _STATUS_OK,
    _U16,
    _U32,
    ERROR_CODES,
    MAX_INFO_BYTES,
    MAX_MESSAGE_BYTES,
    MAX_SIDE,
    REPLY_MAGIC,
    VERSION,
    _as_bytes,
    _check_id,
    _check_image,
    _decode_json_object,
    _decode_str8,
    _encode_json_object,
    _encode_str8,
)
from i2s_flight.link.codec import PayloadError


@dataclass(frozen=True)
class ImagineReply:
    """The service's answer: the subgoal (``rgb``, ``stamp_s`` of the observation,
    ``source`` = the backend's name, ``info`` for the log)."""

    request_id: int
    subgoal: Subgoal


@dataclass(frozen=True)
class ErrorReply:
    """The service refused or failed a request; ``code`` is one of :data:`ERROR_CODES`."""

    request_id: int
    code: str
    message: str
    extra: dict[str, Any] = field(default_factory=dict)

    def __str__(self) -> str:
        return f"{self.code}: {self.message}"


# ---------------------------------------------------------------------------- replies


def encode_reply(request_id: int, subgoal: Subgoal) -> bytes:
    """A subgoal reply; ``subgoal.info`` is made JSON-safe (numpy values become numbers)
    and must stay under 64 KiB. ``pose_true`` (privileged) is not sent."""
    request_id = _check_id("reply.request_id", request_id)
    rgb = np.ascontiguousarray(_check_image("reply.rgb", subgoal.rgb))
    if not math.isfinite(subgoal.stamp_s):
        raise PayloadError(f"reply.stamp_s: must be finite, got {subgoal.stamp_s}")
    info = _encode_json_object("reply.info", dict(subgoal.info), MAX_INFO_BYTES)
    h, w = rgb.shape[:2]
    return b"".join(
        (
            _REPLY_HEAD.pack(REPLY_MAGIC, VERSION, _STATUS_OK, 0, request_id),
            _OK_HEAD.pack(w, h, float(subgoal.stamp_s)),
            _encode_str8("reply.source", subgoal.source),
            _U32.pack(len(info)),
            info,
            rgb.tobytes(),
        )
    )


def encode_error(request_id: int, code: str, message: str) -> bytes:
    """An error reply; a message over 2048 bytes is cut (it is for people, not parsers)."""
    if code not in ERROR_CODES:
        raise PayloadError(f"reply.code: {code!r} is not one of {', '.join(ERROR_CODES)}")
    raw = message.encode("utf-8", errors="replace")
    if len(raw) > MAX_MESSAGE_BYTES:
        raw = raw[: MAX_MESSAGE_BYTES - 3].decode("utf-8", errors="ignore").encode() + b"..."
    return b"".join(
        (
            _REPLY_HEAD.pack(
                REPLY_MAGIC, VERSION, _STATUS_ERROR, 0, _check_id("reply.request_id", request_id)
            ),
            _encode_str8("reply.code", code),
            _U16.pack(len(raw)),
            raw,
        )
    )


def is_reply(data: bytes | bytearray | memoryview) -> bool:
    """Whether a payload starts like a reply of this protocol (a Zenoh error such as
    ``Timeout`` does not)."""
    return bytes(data[:4]) == REPLY_MAGIC


def decode_reply(data: bytes | bytearray | memoryview) -> ImagineReply | ErrorReply:
    """Inverse of :func:`encode_reply` and :func:`encode_error`; :class:`PayloadError` for
    anything else."""
    raw = _as_bytes(data, "reply")
    if len(raw) < _REPLY_HEAD.size:
        raise PayloadError(
            f"reply: truncated: {len(raw)} bytes, the header alone is {_REPLY_HEAD.size}"
        )
    magic, version, status, reserved, request_id = _REPLY_HEAD.unpack_from(raw)
    if magic != REPLY_MAGIC:
        raise PayloadError(f"reply.magic: expected {REPLY_MAGIC!r}, got {magic!r}")
    if version != VERSION:
        raise PayloadError(f"reply.version: expected {VERSION}, got {version}")
    if reserved != 0:
        raise PayloadError(f"reply.reserved: expected 0, got {reserved}")
    offset = _REPLY_HEAD.size
    if status == _STATUS_ERROR:
        code, offset = _decode_str8("reply.code", raw, offset)
        if code not in ERROR_CODES:
            raise PayloadError(f"reply.code: {code!r} is not one of {', '.join(ERROR_CODES)}")
        if len(raw) - offset < _U16.size:
            raise PayloadError("reply.message: truncated before its length")
        (n,) = _U16.unpack_from(raw, offset)
        offset += _U16.size
        if n > MAX_MESSAGE_BYTES or len(raw) - offset != n:
            raise PayloadError(
                f"reply.message: length {n} (limit {MAX_MESSAGE_BYTES}) does not match the "
                f"{len(raw) - offset} bytes left"
            )
        return ErrorReply(int(request_id), code, raw[offset:].decode("utf-8", errors="replace"))
    if status != _STATUS_OK:
        raise PayloadError(f"reply.status: expected 0 (ok) or 1 (error), got {status}")
    if len(raw) - offset < _OK_HEAD.size:
        raise PayloadError("reply: truncated before the image size")
    w, h, stamp_s = _OK_HEAD.unpack_from(raw, offset)
    offset += _OK_HEAD.size
    if not (1 <= w <= MAX_SIDE and 1 <= h <= MAX_SIDE):
        raise PayloadError(f"reply.size: {w}x{h} is outside 1..{MAX_SIDE} pixels a side")
    if not math.isfinite(stamp_s):
        raise PayloadError(f"reply.stamp_s: must be finite, got {stamp_s}")
    source, offset = _decode_str8("reply.source", raw, offset)
    if len(raw) - offset < _U32.size:
        raise PayloadError("reply.info: truncated before its length")
    (n_info,) = _U32.unpack_from(raw, offset)
    offset += _U32.size
    if n_info > MAX_INFO_BYTES:
        raise PayloadError(f"reply.info: {n_info} bytes, the limit is {MAX_INFO_BYTES}")
    expected = offset + n_info + w * h * 3
    if len(raw) != expected:
        what = "truncated" if len(raw) < expected else "trailing bytes"
        raise PayloadError(
            f"reply: {what}: a {w}x{h} subgoal with {n_info} bytes of info needs {expected} "
            f"bytes, got {len(raw)}"
        )
    info = _decode_json_object("reply.info", raw[offset : offset + n_info]) if n_info else {}
    offset += n_info
    rgb = np.frombuffer(raw, dtype=np.uint8, count=w * h * 3, offset=offset).reshape(h, w, 3)
    subgoal = Subgoal(rgb=rgb.copy(), stamp_s=float(stamp_s), source=source, info=info)
    return ImagineReply(int(request_id), subgoal)
