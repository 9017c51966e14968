"""The foresight protocol's request: :class:`ImagineRequest` and its codec."""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

from i2s_flight.foresight.base import Observation
from i2s_flight.foresight.protocol_fields import (
    _REQ_HEAD,
    _U32,
    MAX_AUX_VIEWS,
    MAX_OPTIONS_BYTES,
    MAX_PROMPT_BYTES,
    MAX_REQUEST_BYTES,
    MAX_SIDE,
    REQUEST_MAGIC,
    VERSION,
    _as_bytes,
    _check_id,
    _check_image,
    _check_options,
    _check_prompt,
    _decode_json_object,
    _encode_json_object,
)
from i2s_flight.link.codec import FRAME_MAGIC, PayloadError, decode_frame, encode_frame
from i2s_flight.types import Frame

# ---------------------------------------------------------------------------- messages


@dataclass(frozen=True)
class ImagineRequest:
    """What a client asks: a subgoal from ``observation`` and ``prompt``.

    ``steps`` and ``seed`` override the backend's for this request (backends that take them
    as keyword arguments of ``imagine``); ``timeout_s`` is how long the client waits: the
    service drops the request unserved (:data:`EXPIRED`) if it queued longer than that.
    """

    request_id: int
    observation: Observation
    prompt: str
    steps: int | None = None
    seed: int | None = None
    timeout_s: float | None = None

    def options(self) -> dict[str, Any]:
        """The per-request options that were given, as sent on the wire."""
        opts = {"steps": self.steps, "seed": self.seed, "timeout_s": self.timeout_s}
        return {k: v for k, v in opts.items() if v is not None}


# ---------------------------------------------------------------------------- requests


def encode_request(request: ImagineRequest) -> bytes:
    """Serialise a request; raises :class:`PayloadError` for what the service would refuse
    (a prompt over 512 bytes, more than 4 aux views, an image over 1024 x 1024, ...).
    Depth maps are never sent; ``pose_true`` only if the frames carry it."""
    request_id = _check_id("request.request_id", request.request_id)
    prompt = _check_prompt(request.prompt)
    options = _encode_json_object(
        "request.options", _check_options(request.options()), MAX_OPTIONS_BYTES
    )
    obs = request.observation
    if not isinstance(obs, Observation):
        raise PayloadError(
            f"request.observation: expected an Observation, got {type(obs).__name__}"
        )
    frames = (obs.frame, *obs.aux_frames)
    if len(frames) - 1 > MAX_AUX_VIEWS:
        raise PayloadError(
            f"request.observation.aux_frames: {len(frames) - 1} views, at most {MAX_AUX_VIEWS}"
        )
    parts = [
        _REQ_HEAD.pack(
            REQUEST_MAGIC, VERSION, len(frames) - 1, 0, request_id, len(prompt), len(options)
        ),
        prompt,
        options,
    ]
    for i, frame in enumerate(frames):
        _check_image(f"request.frames[{i}].rgb", frame.rgb)
        if frame.depth_m is not None:
            frame = Frame(frame.rgb, frame.stamp_s, frame.intrinsics, frame.index, frame.pose_true)
        raw = encode_frame(frame)
        parts += [_U32.pack(len(raw)), raw]
    return b"".join(parts)


def peek_request_id(data: bytes | bytearray | memoryview) -> int:
    """The request id of a payload whose header is readable, else 0 (for error replies)."""
    try:
        raw = _as_bytes(data, "request")
        if len(raw) >= _REQ_HEAD.size and raw[:4] == REQUEST_MAGIC:
            return int(_REQ_HEAD.unpack_from(raw)[4])
    except PayloadError:
        pass
    return 0


def decode_request(data: bytes | bytearray | memoryview) -> ImagineRequest:
    """Inverse of :func:`encode_request`. Raises :class:`PayloadError` (naming the field, the
    value and the limit) for anything else: garbage, a truncated or oversized payload, an
    image over 1024 x 1024 or not uint8 RGB, a prompt over 512 bytes, bad options."""
    raw = _as_bytes(data, "request")
    # 1. Size and header.
    if len(raw) > MAX_REQUEST_BYTES:
        raise PayloadError(
            f"request: {len(raw)} bytes is over the {MAX_REQUEST_BYTES} byte limit "
            f"(at most {1 + MAX_AUX_VIEWS} images of {MAX_SIDE}x{MAX_SIDE})"
        )
    if len(raw) < _REQ_HEAD.size:
        raise PayloadError(
            f"request: truncated: {len(raw)} bytes, the header alone is {_REQ_HEAD.size}"
        )
    magic, version, n_aux, reserved, request_id, prompt_len, options_len = _REQ_HEAD.unpack_from(
        raw
    )
    if magic != REQUEST_MAGIC:
        raise PayloadError(f"request.magic: expected {REQUEST_MAGIC!r}, got {magic!r}")
    if version != VERSION:
        raise PayloadError(f"request.version: expected {VERSION}, got {version}")
    if reserved != 0:
        raise PayloadError(f"request.reserved: expected 0, got {reserved}")
    if n_aux > MAX_AUX_VIEWS:
        raise PayloadError(f"request.n_aux: {n_aux} aux views, at most {MAX_AUX_VIEWS}")
    if not 1 <= prompt_len <= MAX_PROMPT_BYTES:
        raise PayloadError(
            f"request.prompt: {prompt_len} bytes of UTF-8, expected 1..{MAX_PROMPT_BYTES}"
        )
    if options_len > MAX_OPTIONS_BYTES:
        raise PayloadError(
            f"request.options: {options_len} bytes, the limit is {MAX_OPTIONS_BYTES}"
        )
    offset = _REQ_HEAD.size
    # 2. Prompt and options.
    if len(raw) < offset + prompt_len + options_len:
        raise PayloadError(
            f"request: truncated: the prompt and options need {prompt_len + options_len} "
            f"bytes, {len(raw) - offset} left"
        )
    try:
        prompt = raw[offset : offset + prompt_len].decode("utf-8")
    except UnicodeDecodeError as e:
        raise PayloadError(f"request.prompt: not UTF-8 ({e.reason} at byte {e.start})") from None
    if "\x00" in prompt:
        raise PayloadError("request.prompt: contains a NUL character")
    offset += prompt_len
    options: dict[str, Any] = {}
    if options_len:
        options = _check_options(
            _decode_json_object("request.options", raw[offset : offset + options_len])
        )
    offset += options_len
    # 3. Frames: the current one, then the aux views.
    frames: list[Frame] = []
    for i in range(1 + n_aux):
        where = f"request.frames[{i}]"
        if len(raw) - offset < _U32.size:
            raise PayloadError(
                f"{where}: truncated: {1 + n_aux} frames announced, the payload ends at byte "
                f"{offset}"
            )
        (n,) = _U32.unpack_from(raw, offset)
        offset += _U32.size
        if n > len(raw) - offset:
            raise PayloadError(
                f"{where}: truncated: frame_len {n} is past the end ({len(raw) - offset} left)"
            )
        chunk = raw[offset : offset + n]
        offset += n
        # The frame header's size, before decoding: a 4096 x 4096 header is refused here.
        if len(chunk) >= 16 and chunk[:4] == FRAME_MAGIC:
            w, h = struct.unpack_from("<II", chunk, 8)
            if not (1 <= w <= MAX_SIDE and 1 <= h <= MAX_SIDE):
                raise PayloadError(f"{where}: {w}x{h} is outside 1..{MAX_SIDE} pixels a side")
        try:
            frame = decode_frame(chunk)
        except PayloadError as e:
            raise PayloadError(f"{where}: {e} (expected a uint8 RGB frame)") from None
        if frame.depth_m is not None:
            raise PayloadError(f"{where}: carries depth_m; the service takes RGB frames only")
        frames.append(frame)
    if offset != len(raw):
        raise PayloadError(f"request: trailing bytes: {len(raw) - offset} after the last frame")
    return ImagineRequest(
        request_id=int(request_id),
        observation=Observation(frames[0], tuple(frames[1:])),
        prompt=prompt,
        **options,
    )
