"""Binary codecs: round trips, every validation path, and fuzzing (only PayloadError escapes)."""

from __future__ import annotations

import contextlib
import struct

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from i2s_flight.link.codec import (
    PayloadError,
    decode_frame,
    decode_json,
    decode_pose,
    decode_twist,
    encode_frame,
    encode_json,
    encode_pose,
    encode_twist,
)
from i2s_flight.types import Frame, Intrinsics, Pose


def make_frame(
    w: int = 8, h: int = 6, pose: bool = True, depth: bool = True, seed: int = 0
) -> Frame:
    rng = np.random.default_rng(seed)
    return Frame(
        rgb=rng.integers(0, 256, size=(h, w, 3), dtype=np.uint8),
        stamp_s=12.345678901,
        intrinsics=Intrinsics(fx=5.5, fy=5.25, cx=(w - 1) / 2, cy=(h - 1) / 2, width=w, height=h),
        index=42,
        pose_true=Pose(p_m=np.array([1.0, -2.0, -3.5]), q_wxyz=np.array([0.9, 0.1, -0.2, 0.3]))
        if pose
        else None,
        depth_m=rng.uniform(0.1, 40.0, size=(h, w)).astype(np.float32) if depth else None,
    )


VALID = encode_frame(make_frame())
VALID_POSE = encode_pose(Pose(p_m=np.array([0.5, 0.0, -1.0]), q_wxyz=np.array([1.0, 0, 0, 0])))


@pytest.mark.parametrize("pose,depth", [(True, True), (False, False), (True, False), (False, True)])
def test_frame_round_trip(pose, depth):
    f = make_frame(pose=pose, depth=depth)
    data = encode_frame(f)
    g = decode_frame(data)
    np.testing.assert_array_equal(g.rgb, f.rgb)
    assert g.stamp_s == f.stamp_s and g.index == f.index and g.intrinsics == f.intrinsics
    if pose:
        assert g.pose_true is not None and f.pose_true is not None
        np.testing.assert_array_equal(g.pose_true.p_m, f.pose_true.p_m)
        np.testing.assert_allclose(g.pose_true.q_wxyz, f.pose_true.q_wxyz, atol=1e-15)
        assert (g.pose_true.parent, g.pose_true.child) == ("ned", "camera")
    else:
        assert g.pose_true is None
    if depth:
        assert g.depth_m is not None and g.depth_m.dtype == np.float32
        np.testing.assert_array_equal(g.depth_m, f.depth_m)
    else:
        assert g.depth_m is None
    assert encode_frame(g) == data
    g.rgb[0, 0, 0] ^= 1  # decoded arrays are writable copies


def test_frame_size_is_header_plus_pixels():
    f = make_frame(w=256, h=256, pose=False, depth=False)
    assert len(encode_frame(f)) == 256 * 256 * 3 + 64


def _corrupt(offset: int, fmt: str, value) -> bytes:
    data = bytearray(VALID)
    struct.pack_into(fmt, data, offset, value)
    return bytes(data)


# Header layout: magic 0, version 4, flags 5, reserved 6, width 8, height 12, index 16,
# stamp 24, fx 32, fy 40, cx 48, cy 56, then the pose.
@pytest.mark.parametrize(
    "data,match",
    [
        (b"", "truncated"),
        (VALID[:30], "truncated"),
        (b"JPEG" + VALID[4:], "frame.magic"),
        (_corrupt(4, "<B", 9), "frame.version: expected 1, got 9"),
        (_corrupt(5, "<B", 0x83), "frame.flags"),
        (_corrupt(6, "<H", 7), "frame.reserved"),
        (_corrupt(8, "<I", 5000), "frame.width: 5000"),
        (_corrupt(12, "<I", 0), "frame.height: 0"),
        (_corrupt(8, "<I", 9), "frame: truncated: 9x6"),
        (_corrupt(24, "<d", float("nan")), "frame.stamp_s: must be finite, got nan"),
        (_corrupt(32, "<d", -1.0), "frame.intrinsics.fx.*-1.0"),
        (_corrupt(56, "<d", float("inf")), "frame.intrinsics.cy.*inf"),
        (_corrupt(64, "<B", 0), "frame.pose_true.parent"),
        (_corrupt(65, "<B", ord(" ")), "frame.pose_true.parent"),
        (_corrupt(64 + 4 + 7, "<d", float("nan")), r"frame.pose_true.p_m: must be finite"),
        (VALID[:70], "frame.pose_true.child: truncated"),
        (VALID + b"\x00", "trailing bytes"),
        (VALID[:-1], "truncated"),
        (VALID[:-4] + struct.pack("<f", float("nan")), r"frame.depth_m: 1 values.*x=7, y=5: nan"),
        (VALID[:-4] + struct.pack("<f", -1.0), r"frame.depth_m.*-1.0"),
    ],
)
def test_bad_frames_say_what_is_wrong(data, match):
    with pytest.raises(PayloadError, match=match):
        decode_frame(data)


def test_bad_quaternion_is_named():
    data = bytearray(VALID)
    q_at = 64 + 4 + 7 + 24  # after the names and p_m
    struct.pack_into("<4d", data, q_at, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(PayloadError, match=r"frame.pose_true.q_wxyz: norm 0"):
        decode_frame(bytes(data))


def test_not_bytes_is_a_payload_error():
    with pytest.raises(PayloadError, match="expected bytes, got str"):
        decode_frame("I2SF")  # type: ignore[arg-type]
    assert decode_frame(bytearray(VALID)).index == 42


def test_encoding_refuses_what_it_could_not_decode():
    f = make_frame()
    bad_depth = Frame(
        rgb=f.rgb, stamp_s=0.0, intrinsics=f.intrinsics, depth_m=np.zeros((2, 2), np.float32)
    )
    with pytest.raises(PayloadError, match=r"frame.depth_m: expected shape \(6, 8\)"):
        encode_frame(bad_depth)
    nan_depth = Frame(
        rgb=f.rgb, stamp_s=0.0, intrinsics=f.intrinsics, depth_m=np.full((6, 8), np.nan, np.float32)
    )
    with pytest.raises(PayloadError, match="finite"):
        encode_frame(nan_depth)
    with pytest.raises(PayloadError, match="frame.index"):
        encode_frame(Frame(rgb=f.rgb, stamp_s=0.0, intrinsics=f.intrinsics, index=-1))
    bad_name = Frame(
        rgb=f.rgb,
        stamp_s=0.0,
        intrinsics=f.intrinsics,
        pose_true=Pose(np.zeros(3), np.array([1.0, 0, 0, 0]), child="my camera"),
    )
    with pytest.raises(PayloadError, match="pose_true.child"):
        encode_frame(bad_name)


def test_pose_round_trip_and_errors():
    pose = Pose(
        p_m=np.array([1.5, -0.25, -2.0]),
        q_wxyz=np.array([0.5, 0.5, -0.5, 0.5]),
        parent="ned",
        child="camera",
    )
    back = decode_pose(encode_pose(pose))
    np.testing.assert_array_equal(back.p_m, pose.p_m)
    np.testing.assert_allclose(back.q_wxyz, pose.q_wxyz, atol=1e-15)
    assert (back.parent, back.child) == ("ned", "camera")
    with pytest.raises(PayloadError, match="pose.magic"):
        decode_pose(b"I2SF" + VALID_POSE[4:])
    with pytest.raises(PayloadError, match="trailing"):
        decode_pose(VALID_POSE + b"x")
    with pytest.raises(PayloadError, match="truncated"):
        decode_pose(VALID_POSE[:-3])
    with pytest.raises(PayloadError, match="pose.reserved"):
        decode_pose(VALID_POSE[:5] + b"\x01" + VALID_POSE[6:])
    data = bytearray(VALID_POSE)
    struct.pack_into("<d", data, 8 + 4 + 7, 1e9)
    with pytest.raises(PayloadError, match="absurd position"):
        decode_pose(bytes(data))


def test_json_helpers():
    obj = {"b": [1, 2.5, "x"], "a": {"nested": True}}
    data = encode_json(obj)
    assert data == b'{"a":{"nested":true},"b":[1,2.5,"x"]}'
    assert decode_json(data) == obj
    assert decode_json(b"[1, 2]", expect=list) == [1, 2]
    for bad, match in [
        (b"\xff\xfe", "not UTF-8"),
        (b"{", "json:"),
        (b'{"x": NaN}', "NaN is not allowed"),
        (b'{"x": 1e999}', "overflows"),
        (b"[1]", "expected a top-level dict, got list"),
        (b"[" * 100000, "json:"),
    ]:
        with pytest.raises(PayloadError, match=match):
            decode_json(bad)
    with pytest.raises(PayloadError, match="cannot encode"):
        encode_json({"x": float("nan")})


DECODERS = (decode_frame, decode_pose, decode_json, decode_twist)


def _only_payload_errors(data: bytes) -> None:
    for decode in DECODERS:
        with contextlib.suppress(PayloadError):
            decode(data)


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.binary(max_size=200))
def test_random_bytes_raise_only_payload_errors(data):
    _only_payload_errors(data)


@settings(max_examples=300, deadline=None)
@given(
    st.sampled_from([b"I2SF\x01", b"I2SF\x01\x03\x00\x00", b"I2SP\x01\x00\x00\x00"]),
    st.binary(max_size=300),
)
def test_random_bytes_after_a_valid_magic_raise_only_payload_errors(prefix, rest):
    _only_payload_errors(prefix + rest)


@settings(max_examples=400, deadline=None)
@given(
    st.sampled_from([VALID, VALID_POSE]),
    st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), min_size=1, max_size=4),
    st.integers(0, 10**6),
)
def test_mutated_valid_payloads_raise_only_payload_errors(valid, flips, cut):
    data = bytearray(valid)
    for at, value in flips:
        data[at % len(data)] = value
    data = data[: max(1, cut % (len(data) + 1))]
    _only_payload_errors(bytes(data))


# ---------------------------------------------------------------------------- twists

VALID_TWIST = encode_twist([0.1, -0.2, 0.3], [0.01, 0.02, -0.03], seq=9, stamp_s=4.25)


@pytest.mark.parametrize("frame", ["camera", "tool", "base"])
def test_twist_round_trip(frame):
    data = encode_twist([1.5, -2.0, 0.0], [0.1, 0.2, 0.3], seq=2**64 - 1, stamp_s=-3.5, frame=frame)
    assert len(data) == 72
    t = decode_twist(data)
    assert (t.frame, t.seq, t.stamp_s) == (frame, 2**64 - 1, -3.5)
    np.testing.assert_array_equal(t.as_vector(), [1.5, -2.0, 0.0, 0.1, 0.2, 0.3])


def test_twist_layout_is_the_documented_one():
    magic, version, frame, reserved, seq, stamp, *vals = struct.unpack("<4sBBHQd6d", VALID_TWIST)
    assert (magic, version, frame, reserved, seq, stamp) == (b"I2ST", 1, 0, 0, 9, 4.25)
    assert vals == [0.1, -0.2, 0.3, 0.01, 0.02, -0.03]


def _twist(**over):
    fields = dict(magic=b"I2ST", version=1, frame=0, reserved=0, seq=1, stamp=0.0)
    fields.update({k: v for k, v in over.items() if k != "vals"})
    vals = over.get("vals", [0.0] * 6)
    return struct.pack("<4sBBHQd6d", *fields.values(), *vals)


@pytest.mark.parametrize(
    "data,match",
    [
        (b"", r"twist: expected exactly 72 bytes, got 0"),
        (VALID_TWIST[:-1], r"twist: expected exactly 72 bytes, got 71"),
        (VALID_TWIST + b"\0", r"twist: expected exactly 72 bytes, got 73"),
        (_twist(magic=b"I2SF"), r"twist.magic: expected b'I2ST', got b'I2SF'"),
        (_twist(version=2), r"twist.version: expected 1, got 2"),
        (_twist(frame=3), r"twist.frame: expected 0..2 .*, got 3"),
        (_twist(reserved=7), r"twist.reserved: expected 0, got 7"),
        (_twist(stamp=float("inf")), r"twist.stamp_s: must be finite, got inf"),
        (_twist(vals=[0, float("nan"), 0, 0, 0, 0]), r"twist.v_m_s\[1\]: must be finite, got nan"),
        (_twist(vals=[0, 0, 0, 0, 0, -float("inf")]), r"twist.w_rad_s\[2\]: must be finite"),
    ],
)
def test_bad_twists_say_what_is_wrong(data, match):
    with pytest.raises(PayloadError, match=match):
        decode_twist(data)


def test_twist_encoding_refuses_what_it_could_not_decode():
    with pytest.raises(PayloadError, match=r"twist.frame: expected one of .*, got 'ned'"):
        encode_twist([0, 0, 0], [0, 0, 0], seq=0, stamp_s=0.0, frame="ned")
    with pytest.raises(PayloadError, match=r"twist.seq: expected an integer in 0..2\^64-1, got -1"):
        encode_twist([0, 0, 0], [0, 0, 0], seq=-1, stamp_s=0.0)
    with pytest.raises(PayloadError, match=r"twist.v_m_s\[0\]: must be finite, got nan"):
        encode_twist([float("nan"), 0, 0], [0, 0, 0], seq=0, stamp_s=0.0)
    with pytest.raises(PayloadError, match=r"twist.w_rad_s: expected 3 numbers, got \[1, 2\]"):
        encode_twist([0, 0, 0], [1, 2], seq=0, stamp_s=0.0)
    with pytest.raises(PayloadError, match=r"twist.stamp_s: expected a number, got 'now'"):
        encode_twist([0, 0, 0], [0, 0, 0], seq=0, stamp_s="now")  # type: ignore[arg-type]


@settings(max_examples=300, deadline=None)
@given(
    st.binary(min_size=0, max_size=100), st.sampled_from([b"", b"I2ST", b"I2ST\x01\x00\x00\x00"])
)
def test_random_twists_raise_only_payload_errors(rest, prefix):
    with contextlib.suppress(PayloadError):
        t = decode_twist(prefix + rest)
        assert np.all(np.isfinite(t.as_vector()))  # whatever decodes is usable as is


@settings(max_examples=300, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 71), st.integers(0, 255)), min_size=1, max_size=4))
def test_mutated_twists_raise_only_payload_errors(flips):
    data = bytearray(VALID_TWIST)
    for at, value in flips:
        data[at] = value
    with contextlib.suppress(PayloadError):
        t = decode_twist(bytes(data))
        assert np.all(np.isfinite(t.as_vector())) and t.frame in ("camera", "tool", "base")
