"""Property-based fuzzing of the Zenoh payload decoders (``fuzz.link_codec``,
``fuzz.foresight``): any bytes decode to a valid object or raise PayloadError with a
message, never another exception. Inputs: random bytes, real encodings with bytes
flipped, cut or appended, headers packed with hostile values, any JSON.
"""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from fuzz import foresight, link_codec
from fuzz.targets import TARGETS
from i2s_flight.link.codec import PayloadError, decode_json
from i2s_flight.robot.arm_link import ArmTelemetry
from tests.fuzz._profile import fuzz_settings

SEEDS = {
    name: [p.read_bytes() for p in sorted(TARGETS[name].corpus.glob("seed-*"))]
    for name in ("link_codec", "foresight")
}


@st.composite
def mutated(draw: st.DrawFn, target: str) -> bytes:
    data = bytearray(draw(st.sampled_from(SEEDS[target])))
    for _ in range(draw(st.integers(1, 4))):
        how = draw(st.sampled_from(["flip", "cut", "append", "splice", "u32", "f64"]))
        at = draw(st.integers(0, max(len(data) - 1, 0)))
        if how == "flip" and data:
            data[at] ^= draw(st.integers(1, 255))
        elif how == "cut":
            del data[at:]
        elif how == "append":
            data += draw(st.binary(min_size=1, max_size=16))
        elif how == "splice":
            data[at:at] = draw(st.binary(max_size=8))
        elif how == "u32" and at + 4 <= len(data):
            data[at : at + 4] = struct.pack(
                "<I", draw(st.sampled_from([0, 1, 2**31, 2**32 - 1, 4096, 4097]))
            )
        elif how == "f64" and at + 8 <= len(data):
            value = draw(st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -0.0, 5e-324]))
            data[at : at + 8] = struct.pack("<d", value)
    return bytes(data)


JSON_LEAVES = st.one_of(
    st.none(), st.booleans(), st.integers(), st.floats(allow_nan=False, allow_infinity=False), st.text(max_size=10),
    st.sampled_from([10**400, -(10**400), 2**64, 1e308, "NaN", [], {}]),
)  # fmt: skip
JSON = st.recursive(
    JSON_LEAVES,
    lambda inner: st.one_of(
        st.lists(inner, max_size=5), st.dictionaries(st.text(max_size=8), inner, max_size=5)
    ),
    max_leaves=20,
)
T_OK = [1.0, 0, 0, 0.4, 0, -1.0, 0, 0, 0, 0, -1.0, 0.4, 0, 0, 0, 1.0]
ARM_STATE = st.fixed_dictionaries(
    {"t_s": st.one_of(JSON_LEAVES, st.floats(allow_nan=False, allow_infinity=False))},
    optional={
        "T_base_cam": st.one_of(
            st.just(T_OK),
            st.lists(JSON_LEAVES, max_size=17),
            st.lists(st.lists(JSON_LEAVES, max_size=4), max_size=4),
        ),
        "frame_index": JSON_LEAVES,
        "gripper_closed": JSON_LEAVES,
        "stopped": JSON_LEAVES,
    },
)


@fuzz_settings(300)
@given(st.binary(max_size=512))
def test_any_bytes_decode_or_raise_payload_error(data: bytes) -> None:
    link_codec.check(data)
    foresight.check(data)


@fuzz_settings(200)
@given(mutated("link_codec"))
def test_mutated_link_payloads_decode_or_raise_payload_error(data: bytes) -> None:
    link_codec.check(data)


@fuzz_settings(150)
@given(mutated("foresight"))
def test_mutated_foresight_payloads_decode_or_raise_payload_error(data: bytes) -> None:
    foresight.check(data)


@fuzz_settings(120)
@given(st.one_of(JSON, ARM_STATE))
def test_any_json_decodes_or_raises_payload_error(obj: Any) -> None:
    link_codec.check(json.dumps(obj).encode())


@pytest.mark.parametrize(
    "state, field",
    [
        ({"t_s": 10**400, "T_base_cam": T_OK}, "state.t_s"),
        ({"t_s": 1.0, "T_base_cam": [10**400] * 16}, "state.T_base_cam"),
        ({"t_s": 1.0, "T_base_cam": [[1, 0, 0], [0, 1, 0]]}, "state.T_base_cam"),
    ],
)
def test_found_arm_states_raise_payload_error_naming_the_field(
    state: dict[str, Any], field: str
) -> None:
    """Found by the JSON property: a 400-digit integer (valid JSON) raised OverflowError
    out of ArmTelemetry.from_json instead of PayloadError."""
    with pytest.raises(PayloadError, match=field):
        ArmTelemetry.from_json(decode_json(json.dumps(state).encode()))


def test_the_seed_corpora_decode() -> None:
    """The committed seeds are real, valid payloads (so the fuzzers start from the inside)."""
    from i2s_flight.foresight.protocol import decode_reply, decode_request
    from i2s_flight.link.codec import decode_frame, decode_twist

    corpus = TARGETS["link_codec"].corpus
    assert decode_frame(Path(corpus / "seed-frame_depth").read_bytes()).depth_m is not None
    assert decode_twist(Path(corpus / "seed-twist_tool").read_bytes()).frame == "tool"
    assert (
        ArmTelemetry.from_json(
            decode_json(Path(corpus / "seed-arm_state").read_bytes())
        ).frame_index
        == 15
    )
    fs = TARGETS["foresight"].corpus
    assert decode_request(Path(fs / "seed-request").read_bytes()).steps == 20
    assert decode_reply(Path(fs / "seed-reply").read_bytes()).request_id == 9
