"""The foresight protocol's limits and error codes, and the field codecs both
messages use (ids, str8, prompt, options, images, JSON objects), each refusing a bad
field with its name and the limit."""

from __future__ import annotations

import json
import math
import re
import struct
from typing import Any

import numpy as np

from i2s_flight.link.codec import PayloadError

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
