"""Property-based fuzzing of the app's MAVLink input path (the pymavlink backend).

After a PX4 HEARTBEAT, messages of every type the backend's reader hands on, with any
field values, go through its parser and ``_on_message`` (``fuzz.mavlink_app``): the
telemetry stays finite and valid, and what would break it is refused with a logged error.
"""

from __future__ import annotations

import logging
import math

import pytest
from hypothesis import given
from hypothesis import strategies as st
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from fuzz.mavlink_app import PENDING_COMMAND, PENDING_PARAM, TYPES, AppHarness
from tests.fuzz._mav import message
from tests.fuzz._profile import fuzz_settings

NAN, INF = math.nan, math.inf
HINTS = {
    "target_system": st.sampled_from([0, 245, 1]),
    "command": st.one_of(st.just(PENDING_COMMAND), st.integers(0, 65535)),
    "param_id": st.sampled_from([PENDING_PARAM.encode(), b"OTHER", b""]),
    "landed_state": st.integers(0, 255),
    "autopilot": st.sampled_from(
        [mavlink2.MAV_AUTOPILOT_PX4, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, 0, 8]
    ),
}
MAV = mavlink2.MAVLink(None, srcSystem=1, srcComponent=1)
HEARTBEAT = bytes(MAV.heartbeat_encode(2, mavlink2.MAV_AUTOPILOT_PX4, 0x9D, 6 << 16, 4).pack(MAV))
MESSAGES = st.one_of(*[message(mavlink2, t, HINTS) for t in TYPES])


def _packed(msg: object) -> bytes:
    return bytes(msg.pack(MAV))  # type: ignore[attr-defined]


@fuzz_settings(80)
@given(st.lists(st.one_of(MESSAGES.map(_packed), st.binary(max_size=64)), max_size=12))
def test_any_messages_keep_the_telemetry_valid(chunks: list[bytes]) -> None:
    AppHarness().feed(HEARTBEAT + b"".join(chunks))


BAD = {
    "NaN position": MAV.local_position_ned_encode(1000, NAN, 0.0, -1.0, 0.0, 0.0, 0.0),
    "infinite velocity": MAV.local_position_ned_encode(1000, 0.0, 0.0, -1.0, INF, 0.0, 0.0),
    "zero quaternion": MAV.attitude_quaternion_encode(1000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
    "yaw of 100 rad": MAV.attitude_encode(1000, 0.0, 0.0, 100.0, 0.0, 0.0, 0.0),
    "landed state 200": MAV.extended_sys_state_encode(0, 200),
    "home at NaN": MAV.home_position_encode(0, 0, 0, NAN, 0.0, 0.0, [1, 0, 0, 0], 0, 0, 0),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_a_bad_message_is_refused_logged_and_the_last_good_value_kept(
    name: str, caplog: pytest.LogCaptureFixture
) -> None:
    """Found by the fuzzer (tests/fuzz/corpus/mavlink_app/crash-*): these went straight into
    the telemetry (a NaN position, a quaternion of norm 0, a landed state of 200)."""
    h = AppHarness()
    good = [
        MAV.local_position_ned_encode(900, 1.0, 2.0, -3.0, 0.1, 0.0, 0.0),
        MAV.attitude_quaternion_encode(900, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0),
        MAV.extended_sys_state_encode(0, 2),
    ]
    h.feed(HEARTBEAT + b"".join(_packed(m) for m in good))
    before = h.ap.telemetry()
    with caplog.at_level(logging.ERROR, logger="i2s_flight.autopilot.mavlink_checks"):
        assert h.feed(_packed(BAD[name])) == 1
    after = h.ap.telemetry()
    assert after.p_ned_m.tolist() == before.p_ned_m.tolist()
    assert after.q_ned_frd.tolist() == before.q_ned_frd.tolist()
    assert after.landed_state == before.landed_state == 2
    assert f"bad {BAD[name].get_type()}" in caplog.text and "refused" in caplog.text


def test_good_telemetry_still_arrives() -> None:
    h = AppHarness()
    h.feed(HEARTBEAT + _packed(MAV.attitude_encode(5, 0.1, -0.2, 3.1, 0, 0, 0)))
    h.feed(_packed(MAV.local_position_ned_encode(1500, 1.0, 2.0, -3.0, 0.5, 0.0, 0.0)))
    t = h.ap.telemetry()
    assert t.p_ned_m.tolist() == [1.0, 2.0, -3.0] and t.stamp_s == 1.5
    assert abs(t.yaw_rad - 3.1) < 1e-6 and abs(float((t.q_ned_frd**2).sum()) - 1.0) < 1e-6
