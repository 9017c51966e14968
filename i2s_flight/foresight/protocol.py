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
"""

from __future__ import annotations

import json
import math
import re
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from i2s_flight.foresight.base import Observation, Subgoal
from i2s_flight.link.codec import FRAME_MAGIC, PayloadError, decode_frame, encode_frame
from i2s_flight.types import Frame

REQUEST_MAGIC = b"I2SQ"
REPLY_MAGIC = b"I2SR"
VERSION = 1

#: Largest image side (pixels) in a request or a reply.
MAX_SIDE = 1024
#: Longest prompt, in bytes of UTF-8.
MAX_PROMPT_BYTES = 512
#: Most extra views besides the current frame.
MAX_AUX_VIEWS = 4
MAX_OPTIONS_BYTES = 1024
MAX_INFO_BYTES = 64 * 1024
MAX_MESSAGE_BYTES = 2048
MAX_STEPS = 1000
MAX_TIMEOUT_S = 3600.0
#: The frame codec's header plus its largest pose block (two str8 names, 7 x f64).
_FRAME_HEAD_BYTES = struct.calcsize("<4sBBHIIQd4d")
_FRAME_OVERHEAD = _FRAME_HEAD_BYTES + 2 * 256 + 56
#: The largest request: header, prompt, options and five 1024 x 1024 frames.
MAX_REQUEST_BYTES = (
    24
    + MAX_PROMPT_BYTES
    + MAX_OPTIONS_BYTES
    + (1 + MAX_AUX_VIEWS) * (4 + _FRAME_OVERHEAD + MAX_SIDE * MAX_SIDE * 3)
)

MALFORMED, BUSY, EXPIRED, FAILED = "malformed", "busy", "expired", "failed"
UNSUPPORTED, STOPPING = "unsupported", "stopping"
ERROR_CODES = (MALFORMED, BUSY, EXPIRED, FAILED, UNSUPPORTED, STOPPING)

_REQ_HEAD = struct.Struct("<4sBBHQHH")
_REPLY_HEAD = struct.Struct("<4sBBHQ")
_OK_HEAD = struct.Struct("<IId")
_U32 = struct.Struct("<I")
_U16 = struct.Struct("<H")
_NAME = re.compile(rb"^[A-Za-z0-9_\-]+$")
_STATUS_OK, _STATUS_ERROR = 0, 1
_MAX_ID = 2**64 - 1
_MAX_SEED = 2**63 - 1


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


# ---------------------------------------------------------------------------- helpers


def _as_bytes(data: object, what: str) -> bytes:
    if isinstance(data, bytes):
        return data
    if isinstance(data, (bytearray, memoryview)):
        return bytes(data)
    raise PayloadError(f"{what}: expected bytes, got {type(data).__name__}")


def _check_id(field_name: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise PayloadError(f"{field_name}: expected an integer, got {type(value).__name__}")
    if not 0 <= int(value) <= _MAX_ID:
        raise PayloadError(f"{field_name}: {value} is outside 0..2^64-1")
    return int(value)


def _encode_str8(field_name: str, text: str) -> bytes:
    raw = text.encode("ascii", errors="replace") if isinstance(text, str) else b""
    if not (1 <= len(raw) <= 255 and _NAME.match(raw)):
        raise PayloadError(f"{field_name}: {text!r} must be 1-255 characters of [A-Za-z0-9_-]")
    return bytes([len(raw)]) + raw


def _decode_str8(field_name: str, data: bytes, offset: int) -> tuple[str, int]:
    if offset >= len(data):
        raise PayloadError(f"{field_name}: truncated at byte {offset} ({len(data)} bytes)")
    n = data[offset]
    raw = data[offset + 1 : offset + 1 + n]
    if len(raw) != n:
        raise PayloadError(f"{field_name}: truncated: length byte says {n}, {len(raw)} left")
    if n == 0 or not _NAME.match(raw):
        raise PayloadError(f"{field_name}: {raw[:16]!r} is not a name of [A-Za-z0-9_-]+")
    return raw.decode("ascii"), offset + 1 + n


def _check_prompt(prompt: object) -> bytes:
    if not isinstance(prompt, str):
        raise PayloadError(f"request.prompt: expected a str, got {type(prompt).__name__}")
    raw = prompt.encode("utf-8", errors="strict")
    if not 1 <= len(raw) <= MAX_PROMPT_BYTES:
        raise PayloadError(
            f"request.prompt: {len(raw)} bytes of UTF-8, expected 1..{MAX_PROMPT_BYTES}"
        )
    if "\x00" in prompt:
        raise PayloadError("request.prompt: contains a NUL character")
    return raw


def _check_options(opts: dict[str, Any]) -> dict[str, Any]:
    """The per-request options, checked; raises PayloadError naming the bad one."""
    known = {"steps", "seed", "timeout_s"}
    unknown = sorted(set(opts) - known)
    if unknown:
        raise PayloadError(
            f"request.options: unknown option {unknown[0]!r}; known: {', '.join(sorted(known))}"
        )
    out: dict[str, Any] = {}
    for name, lo, hi in (("steps", 1, MAX_STEPS), ("seed", 0, _MAX_SEED)):
        if name in opts:
            v = opts[name]
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
                raise PayloadError(f"request.options.{name}: expected an integer, got {v!r}")
            if not lo <= int(v) <= hi:
                raise PayloadError(f"request.options.{name}: {v} is outside {lo}..{hi}")
            out[name] = int(v)
    if "timeout_s" in opts:
        v = opts["timeout_s"]
        ok = isinstance(v, (int, float)) and not isinstance(v, bool)
        if not (ok and math.isfinite(v) and 0 < v <= MAX_TIMEOUT_S):
            raise PayloadError(
                f"request.options.timeout_s: expected seconds in (0, {MAX_TIMEOUT_S:g}], got {v!r}"
            )
        out["timeout_s"] = float(v)
    return out


def _check_image(field_name: str, rgb: object) -> np.ndarray:
    if not isinstance(rgb, np.ndarray):
        raise PayloadError(f"{field_name}: expected a numpy array, got {type(rgb).__name__}")
    if rgb.ndim != 3 or rgb.shape[2] != 3:
        raise PayloadError(f"{field_name}: expected an HxWx3 RGB image, got shape {rgb.shape}")
    if rgb.dtype != np.uint8:
        raise PayloadError(f"{field_name}: expected dtype uint8 (RGB), got {rgb.dtype}")
    h, w = rgb.shape[:2]
    if not (1 <= w <= MAX_SIDE and 1 <= h <= MAX_SIDE):
        raise PayloadError(f"{field_name}: {w}x{h} is outside 1..{MAX_SIDE} pixels a side")
    return rgb


def jsonable(obj: Any, depth: int = 0) -> Any:
    """``obj`` as plain JSON values: numpy scalars and arrays become numbers and lists,
    non-finite floats None, anything else its ``str``."""
    if depth > 16:
        return str(obj)
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.ndarray):
        return jsonable(obj.tolist(), depth + 1) if obj.size <= 256 else f"array{obj.shape}"
    if isinstance(obj, dict):
        return {str(k): jsonable(v, depth + 1) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v, depth + 1) for v in obj]
    return str(obj)


def _decode_json_object(field_name: str, raw: bytes) -> dict[str, Any]:
    def no_constant(name: str) -> Any:
        raise PayloadError(f"{field_name}: {name} is not JSON")

    try:
        obj = json.loads(raw.decode("utf-8"), parse_constant=no_constant)
    except UnicodeDecodeError as e:
        raise PayloadError(f"{field_name}: not UTF-8 ({e.reason} at byte {e.start})") from None
    except RecursionError:
        raise PayloadError(f"{field_name}: nested too deeply") from None
    except ValueError as e:
        if isinstance(e, PayloadError):
            raise
        raise PayloadError(f"{field_name}: not JSON: {e}") from None
    if not isinstance(obj, dict):
        raise PayloadError(f"{field_name}: expected a JSON object, got {type(obj).__name__}")
    return obj


def _encode_json_object(field_name: str, obj: dict[str, Any], limit: int) -> bytes:
    raw = json.dumps(jsonable(obj), separators=(",", ":"), allow_nan=False).encode("utf-8")
    if len(raw) > limit:
        raise PayloadError(f"{field_name}: {len(raw)} bytes of JSON, the limit is {limit}")
    return raw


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
