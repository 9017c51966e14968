"""Validated binary codecs for what travels over the link (no Zenoh import here).

Frame (``encode_frame`` / ``decode_frame``), all little-endian::

    magic "I2SF" | version u8 = 1 | flags u8 (bit 0: pose, bit 1: depth) | reserved u16 = 0
    width u32 | height u32 | index u64 | stamp_s f64 | fx fy cx cy f64
    [pose: parent str8 | child str8 | p_m 3 x f64 | q_wxyz 4 x f64]
    rgb: height x width x 3 u8, row-major
    [depth_m: height x width f32]

Pose (``encode_pose`` / ``decode_pose``; render requests)::

    magic "I2SP" | version u8 = 1 | reserved 3 x u8 = 0 | parent str8 | child str8 | p_m 3 x f64 | q_wxyz 4 x f64

Twist (``encode_twist`` / ``decode_twist``; arm velocity commands, 72 bytes)::

    magic "I2ST" | version u8 = 1 | frame u8 (0 camera, 1 tool, 2 base) | reserved u16 = 0
    seq u64 | stamp_s f64 | v_m_s 3 x f64 | w_rad_s 3 x f64

``str8`` is a u8 length and that many ASCII bytes matching ``[A-Za-z0-9_-]+``.
A payload must have exactly the length its header implies. Decoding anything else
raises :class:`PayloadError`, whose message names the field, the bad value and what
was expected; decoders never raise anything else.
"""

from __future__ import annotations

import json
import math
import re
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from i2s_flight.types import Frame, Intrinsics, Pose

FRAME_MAGIC = b"I2SF"
POSE_MAGIC = b"I2SP"
TWIST_MAGIC = b"I2ST"
VERSION = 1
MAX_DIMENSION = 4096
MAX_JSON_BYTES = 1 << 20
_FLAG_POSE = 0x01
_FLAG_DEPTH = 0x02

_FRAME_HEAD = struct.Struct("<4sBBHIIQd4d")
_POSE_HEAD = struct.Struct("<4sB3s")
_POSE_BODY = struct.Struct("<3d4d")
_NAME = re.compile(rb"^[A-Za-z0-9_\-]+$")


class PayloadError(ValueError):
    """A payload that cannot be decoded (or a value that cannot be encoded)."""


# ---------------------------------------------------------------------------- helpers


def _bytes(data: object, what: str) -> bytes:
    if isinstance(data, bytes):
        return data
    if isinstance(data, (bytearray, memoryview)):
        return bytes(data)
    raise PayloadError(f"{what}: expected bytes, got {type(data).__name__}")


def _preview(b: bytes) -> str:
    return repr(b[:8]) + ("..." if len(b) > 8 else "")


def _finite(field: str, value: float) -> float:
    if not math.isfinite(value):
        raise PayloadError(f"{field}: must be finite, got {value}")
    return value


def _encode_name(field: str, name: str) -> bytes:
    raw = name.encode("ascii", errors="replace") if isinstance(name, str) else b""
    if not (1 <= len(raw) <= 255 and _NAME.match(raw)):
        raise PayloadError(f"{field}: {name!r} must be 1-255 characters of [A-Za-z0-9_-]")
    return bytes([len(raw)]) + raw


def _decode_name(field: str, data: bytes, offset: int) -> tuple[str, int]:
    if offset >= len(data):
        raise PayloadError(f"{field}: truncated at byte {offset} (payload is {len(data)} bytes)")
    n = data[offset]
    raw = data[offset + 1 : offset + 1 + n]
    if len(raw) != n:
        raise PayloadError(f"{field}: truncated: length byte says {n}, {len(raw)} bytes left")
    if n == 0 or not _NAME.match(raw):
        raise PayloadError(f"{field}: {_preview(raw)} is not a name of [A-Za-z0-9_-]+")
    return raw.decode("ascii"), offset + 1 + n


def _pose_body(field: str, pose: Pose) -> bytes:
    p = np.asarray(pose.p_m, dtype=np.float64).reshape(3)
    q = np.asarray(pose.q_wxyz, dtype=np.float64).reshape(4)
    if not (np.all(np.isfinite(p)) and np.all(np.isfinite(q))):
        raise PayloadError(f"{field}: non-finite pose p={p}, q={q}")
    return (
        _encode_name(f"{field}.parent", pose.parent)
        + _encode_name(f"{field}.child", pose.child)
        + _POSE_BODY.pack(*p, *q)
    )


def _decode_pose_body(field: str, data: bytes, offset: int) -> tuple[Pose, int]:
    parent, offset = _decode_name(f"{field}.parent", data, offset)
    child, offset = _decode_name(f"{field}.child", data, offset)
    if len(data) - offset < _POSE_BODY.size:
        raise PayloadError(
            f"{field}: truncated: need {_POSE_BODY.size} bytes for p_m and q_wxyz, {len(data) - offset} left"
        )
    vals = _POSE_BODY.unpack_from(data, offset)
    p, q = np.array(vals[:3]), np.array(vals[3:])
    for name, arr in (("p_m", p), ("q_wxyz", q)):
        if not np.all(np.isfinite(arr)):
            raise PayloadError(f"{field}.{name}: must be finite, got {arr.tolist()}")
    if np.abs(p).max() > 1e7:
        raise PayloadError(f"{field}.p_m: absurd position {p.tolist()} (|p| > 1e7 m)")
    norm = float(np.linalg.norm(q)) if np.abs(q).max() <= 2.0 else float("inf")
    if not 0.5 < norm < 2.0:
        raise PayloadError(f"{field}.q_wxyz: norm {norm:.3g} is not near 1 (q = {q.tolist()})")
    return Pose(p_m=p, q_wxyz=q, parent=parent, child=child), offset + _POSE_BODY.size


# ---------------------------------------------------------------------------- frames


def encode_frame(frame: Frame) -> bytes:
    """Serialise a :class:`Frame` (rgb, stamp, index, intrinsics, optional pose and depth)."""
    K = frame.intrinsics
    W, H = K.width, K.height
    if not (1 <= W <= MAX_DIMENSION and 1 <= H <= MAX_DIMENSION):
        raise PayloadError(f"frame.intrinsics: size {W}x{H} is outside 1..{MAX_DIMENSION}")
    if not 0 <= frame.index < 2**64:
        raise PayloadError(f"frame.index: must be in 0..2^64-1, got {frame.index}")
    for name in ("cx", "cy"):
        _finite(f"frame.intrinsics.{name}", getattr(K, name))
    flags = 0
    tail = b""
    if frame.pose_true is not None:
        flags |= _FLAG_POSE
        tail = _pose_body("frame.pose_true", frame.pose_true)
    depth_bytes = b""
    if frame.depth_m is not None:
        depth = np.asarray(frame.depth_m)
        if depth.shape != (H, W):
            raise PayloadError(f"frame.depth_m: expected shape {(H, W)}, got {depth.shape}")
        depth = depth.astype("<f4", copy=False)
        if not np.all(np.isfinite(depth)) or depth.min() < 0:
            raise PayloadError("frame.depth_m: values must be finite and >= 0")
        flags |= _FLAG_DEPTH
        depth_bytes = depth.tobytes(order="C")
    head = _FRAME_HEAD.pack(
        FRAME_MAGIC, VERSION, flags, 0, W, H, frame.index, frame.stamp_s, K.fx, K.fy, K.cx, K.cy
    )
    rgb = np.ascontiguousarray(frame.rgb, dtype=np.uint8)
    return b"".join((head, tail, rgb.tobytes(), depth_bytes))


def decode_frame(data: bytes | bytearray | memoryview) -> Frame:
    """Inverse of :func:`encode_frame`; raises :class:`PayloadError` on any bad input."""
    data = _bytes(data, "frame")
    if len(data) < _FRAME_HEAD.size:
        raise PayloadError(
            f"frame: truncated: {len(data)} bytes, the header alone is {_FRAME_HEAD.size}"
        )
    magic, version, flags, reserved, W, H, index, stamp_s, fx, fy, cx, cy = _FRAME_HEAD.unpack_from(
        data
    )
    if magic != FRAME_MAGIC:
        raise PayloadError(f"frame.magic: expected {FRAME_MAGIC!r}, got {magic!r}")
    if version != VERSION:
        raise PayloadError(f"frame.version: expected {VERSION}, got {version}")
    if flags & ~(_FLAG_POSE | _FLAG_DEPTH):
        raise PayloadError(f"frame.flags: unknown bits in {flags:#04x}")
    if reserved != 0:
        raise PayloadError(f"frame.reserved: expected 0, got {reserved}")
    for name, value in (("width", W), ("height", H)):
        if not 1 <= value <= MAX_DIMENSION:
            raise PayloadError(f"frame.{name}: {value} is outside 1..{MAX_DIMENSION}")
    _finite("frame.stamp_s", stamp_s)
    for name, value in (("fx", fx), ("fy", fy)):
        if not (math.isfinite(value) and 0.0 < value < 1e6):
            raise PayloadError(
                f"frame.intrinsics.{name}: expected finite and in (0, 1e6), got {value}"
            )
    for name, value in (("cx", cx), ("cy", cy)):
        if not (math.isfinite(value) and abs(value) < 1e6):
            raise PayloadError(
                f"frame.intrinsics.{name}: expected finite and |value| < 1e6, got {value}"
            )
    offset = _FRAME_HEAD.size
    pose = None
    if flags & _FLAG_POSE:
        pose, offset = _decode_pose_body("frame.pose_true", data, offset)
    n_rgb = W * H * 3
    n_depth = W * H * 4 if flags & _FLAG_DEPTH else 0
    expected = offset + n_rgb + n_depth
    if len(data) != expected:
        what = "truncated" if len(data) < expected else "trailing bytes"
        raise PayloadError(
            f"frame: {what}: {W}x{H} rgb{' + depth' if n_depth else ''} needs {expected} bytes, got {len(data)}"
        )
    rgb = np.frombuffer(data, dtype=np.uint8, count=n_rgb, offset=offset).reshape(H, W, 3).copy()
    depth = None
    if n_depth:
        depth = np.frombuffer(data, dtype="<f4", count=W * H, offset=offset + n_rgb).reshape(H, W)
        depth = depth.astype(np.float32)
        bad = ~np.isfinite(depth) | (depth < 0)
        if bad.any():
            y, x = (int(v) for v in np.argwhere(bad)[0])
            raise PayloadError(
                f"frame.depth_m: {int(bad.sum())} values are not finite and >= 0 (first at x={x}, y={y}: {depth[y, x]})"
            )
    try:
        K = Intrinsics(fx=fx, fy=fy, cx=cx, cy=cy, width=W, height=H)
        return Frame(
            rgb=rgb, stamp_s=stamp_s, intrinsics=K, index=index, pose_true=pose, depth_m=depth
        )
    except ValueError as e:  # belt and braces: the checks above should have caught it
        raise PayloadError(f"frame: {e}") from None


# ---------------------------------------------------------------------------- poses


def encode_pose(pose: Pose) -> bytes:
    return _POSE_HEAD.pack(POSE_MAGIC, VERSION, b"\0\0\0") + _pose_body("pose", pose)


def decode_pose(data: bytes | bytearray | memoryview) -> Pose:
    data = _bytes(data, "pose")
    if len(data) < _POSE_HEAD.size:
        raise PayloadError(
            f"pose: truncated: {len(data)} bytes, the header alone is {_POSE_HEAD.size}"
        )
    magic, version, reserved = _POSE_HEAD.unpack_from(data)
    if magic != POSE_MAGIC:
        raise PayloadError(f"pose.magic: expected {POSE_MAGIC!r}, got {magic!r}")
    if version != VERSION:
        raise PayloadError(f"pose.version: expected {VERSION}, got {version}")
    if reserved != b"\0\0\0":
        raise PayloadError(f"pose.reserved: expected zeros, got {reserved!r}")
    pose, offset = _decode_pose_body("pose", data, _POSE_HEAD.size)
    if offset != len(data):
        raise PayloadError(f"pose: trailing bytes: {len(data) - offset} after the pose")
    return pose


# ---------------------------------------------------------------------------- json


def encode_json(obj: Any) -> bytes:
    """Compact UTF-8 JSON; NaN and infinities are refused (they are not JSON)."""
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False, sort_keys=True).encode(
            "utf-8"
        )
    except (TypeError, ValueError) as e:
        raise PayloadError(f"json: cannot encode {type(obj).__name__}: {e}") from None


def _no_constant(name: str) -> Any:
    raise PayloadError(f"json: {name} is not allowed")


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise PayloadError(f"json: number {text[:20]} overflows to {value}")
    return value


def decode_json(data: bytes | bytearray | memoryview, expect: type | None = dict) -> Any:
    """Parse UTF-8 JSON (at most 1 MiB); ``expect`` checks the top-level type."""
    data = _bytes(data, "json")
    if len(data) > MAX_JSON_BYTES:
        raise PayloadError(f"json: {len(data)} bytes is over the {MAX_JSON_BYTES} byte limit")
    try:
        obj = json.loads(
            data.decode("utf-8"), parse_constant=_no_constant, parse_float=_finite_float
        )
    except UnicodeDecodeError as e:
        raise PayloadError(f"json: not UTF-8 ({e.reason} at byte {e.start})") from None
    except RecursionError:
        raise PayloadError("json: nested too deeply") from None
    except ValueError as e:  # JSONDecodeError and PayloadError from parse_constant
        if isinstance(e, PayloadError):
            raise
        raise PayloadError(f"json: {e}") from None
    if expect is not None and not isinstance(obj, expect):
        raise PayloadError(
            f"json: expected a top-level {expect.__name__}, got {type(obj).__name__}"
        )
    return obj


# ---------------------------------------------------------------------------- twists

#: Wire codes of the frames a twist command may be expressed in (manipulation/arm.py).
TWIST_WIRE_FRAMES: tuple[str, ...] = ("camera", "tool", "base")
_TWIST = struct.Struct("<4sBBHQd3d3d")


@dataclass(frozen=True)
class TwistCommand:
    """A decoded twist command: linear ``v_m_s`` and angular ``w_rad_s`` in ``frame``
    (one of :data:`TWIST_WIRE_FRAMES`), the sender's sequence number and stamp (its clock)."""

    v_m_s: np.ndarray
    w_rad_s: np.ndarray
    frame: str = "camera"
    seq: int = 0
    stamp_s: float = 0.0

    def as_vector(self) -> np.ndarray:
        """``[vx vy vz wx wy wz]`` (m/s, rad/s)."""
        return np.concatenate([self.v_m_s, self.w_rad_s])


def _twist_values(field: str, values: Any) -> list[float]:
    try:
        arr = np.asarray(values, dtype=np.float64).reshape(3)
    except (TypeError, ValueError):
        raise PayloadError(f"{field}: expected 3 numbers, got {values!r}") from None
    for i, x in enumerate(arr):
        _finite(f"{field}[{i}]", float(x))
    return [float(x) for x in arr]


def encode_twist(
    v_m_s: Any, w_rad_s: Any, *, seq: int, stamp_s: float, frame: str = "camera"
) -> bytes:
    """Serialise a twist command (``v_m_s``, ``w_rad_s``: 3 finite numbers each)."""
    if frame not in TWIST_WIRE_FRAMES:
        raise PayloadError(f"twist.frame: expected one of {TWIST_WIRE_FRAMES}, got {frame!r}")
    if isinstance(seq, bool) or not isinstance(seq, (int, np.integer)) or not 0 <= seq < 2**64:
        raise PayloadError(f"twist.seq: expected an integer in 0..2^64-1, got {seq!r}")
    try:
        stamp = _finite("twist.stamp_s", float(stamp_s))
    except (TypeError, ValueError) as e:
        if isinstance(e, PayloadError):
            raise
        raise PayloadError(f"twist.stamp_s: expected a number, got {stamp_s!r}") from None
    v = _twist_values("twist.v_m_s", v_m_s)
    w = _twist_values("twist.w_rad_s", w_rad_s)
    return _TWIST.pack(
        TWIST_MAGIC, VERSION, TWIST_WIRE_FRAMES.index(frame), 0, int(seq), stamp, *v, *w
    )


def decode_twist(data: bytes | bytearray | memoryview) -> TwistCommand:
    """Inverse of :func:`encode_twist`; raises :class:`PayloadError` on any bad input."""
    data = _bytes(data, "twist")
    if len(data) != _TWIST.size:
        raise PayloadError(
            f"twist: expected exactly {_TWIST.size} bytes, got {len(data)} ({_preview(data)})"
        )
    magic, version, frame, reserved, seq, stamp_s, *vals = _TWIST.unpack(data)
    if magic != TWIST_MAGIC:
        raise PayloadError(f"twist.magic: expected {TWIST_MAGIC!r}, got {magic!r}")
    if version != VERSION:
        raise PayloadError(f"twist.version: expected {VERSION}, got {version}")
    if frame >= len(TWIST_WIRE_FRAMES):
        raise PayloadError(
            f"twist.frame: expected 0..{len(TWIST_WIRE_FRAMES) - 1} {TWIST_WIRE_FRAMES}, got {frame}"
        )
    if reserved != 0:
        raise PayloadError(f"twist.reserved: expected 0, got {reserved}")
    _finite("twist.stamp_s", stamp_s)
    v = _twist_values("twist.v_m_s", vals[:3])
    w = _twist_values("twist.w_rad_s", vals[3:])
    return TwistCommand(
        v_m_s=np.array(v),
        w_rad_s=np.array(w),
        frame=TWIST_WIRE_FRAMES[frame],
        seq=int(seq),
        stamp_s=float(stamp_s),
    )
