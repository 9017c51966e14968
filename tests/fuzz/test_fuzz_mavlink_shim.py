"""Property-based fuzzing of the SITL shim's MAVLink input path (instance 221).

Sequences of well-formed messages of every type the shim handles, with any field values
(NaN, infinities, float32 extremes, any target ids, commands and masks), mixed with raw
bytes and broken packets, go over loopback UDP to a real endpoint (``fuzz.mavlink_shim``):
no handler raises, no non-finite used field becomes a setpoint, the vehicle stays
finite, and afterwards the shim still answers REQUEST_MESSAGE(HEARTBEAT).
"""

from __future__ import annotations

import math
import os

from hypothesis import given
from hypothesis import strategies as st

os.environ.setdefault("MAVLINK20", "1")

from fuzz.mavlink_shim import MAVLINK, TYPES, ShimHarness, bad_setpoint, pack  # noqa: E402
from sitl.mavlink_px4 import (  # noqa: E402
    CMD_COMPONENT_ARM_DISARM,
    CMD_DO_REPOSITION,
    CMD_DO_SET_MODE,
    CMD_GET_MESSAGE_INTERVAL,
    CMD_NAV_LAND,
    CMD_NAV_RETURN_TO_LAUNCH,
    CMD_NAV_TAKEOFF,
    CMD_REQUEST_AUTOPILOT_CAPABILITIES,
    CMD_REQUEST_MESSAGE,
    CMD_SET_MESSAGE_INTERVAL,
)
from tests.fuzz._mav import message  # noqa: E402
from tests.fuzz._profile import fuzz_settings  # noqa: E402

INSTANCE = 221
NAN = math.nan
COMMANDS = [
    CMD_COMPONENT_ARM_DISARM, CMD_NAV_TAKEOFF, CMD_NAV_LAND, CMD_NAV_RETURN_TO_LAUNCH, CMD_DO_SET_MODE,
    CMD_DO_REPOSITION, CMD_REQUEST_MESSAGE, CMD_REQUEST_AUTOPILOT_CAPABILITIES, CMD_SET_MESSAGE_INTERVAL,
    CMD_GET_MESSAGE_INTERVAL,
]  # fmt: skip
HINTS = {
    "target_system": st.sampled_from([0, 1, 1, 1, 2, 255]),
    "target_component": st.sampled_from([0, 1, 1, 190]),
    "command": st.one_of(st.sampled_from(COMMANDS), st.integers(0, 65535)),
    "coordinate_frame": st.one_of(st.sampled_from([1, 7, 8, 9]), st.integers(0, 255)),
    "type_mask": st.one_of(
        st.sampled_from([0x5C7, 0xDF8, 0x0, 0xFFF, 0x9C7, 0x7]), st.integers(0, 65535)
    ),
    "param_id": st.sampled_from(
        [b"MIS_TAKEOFF_ALT", b"MPC_XY_VEL_MAX", b"COM_OF_LOSS_T", b"NOPE", b""]
    ),
}
MAV = MAVLINK.MAVLink(None, srcSystem=255, srcComponent=190)
MESSAGES = st.one_of(*[message(MAVLINK, t, HINTS) for t in TYPES])


def _packed(msg: object) -> bytes:
    return bytes(msg.pack(MAV))  # type: ignore[attr-defined]


ARM_OFFBOARD = [
    _packed(
        MAV.set_position_target_local_ned_encode(
            0, 1, 1, 8, 0x5C7, 0, 0, 0, 0.2, 0, 0, 0, 0, 0, 0, 0
        )
    ),
    _packed(MAV.command_long_encode(1, 1, CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)),
    _packed(MAV.command_long_encode(1, 1, CMD_DO_SET_MODE, 0, 1, 6, 0, 0, 0, 0, 0)),
]
DATAGRAM = st.one_of(
    MESSAGES.map(lambda m: (_packed(m), False)),
    st.tuples(MESSAGES.map(_packed), st.booleans()),
    st.tuples(st.lists(MESSAGES.map(_packed), min_size=2, max_size=3).map(b"".join), st.booleans()),
    st.tuples(st.binary(max_size=300), st.booleans()),
    MESSAGES.map(_packed).flatmap(lambda b: st.integers(1, len(b)).map(lambda n: (b[:-n], False))),
)


@fuzz_settings(100)
@given(armed=st.booleans(), datagrams=st.lists(DATAGRAM, min_size=1, max_size=6))
def test_any_messages_leave_the_shim_sound_and_answering(
    armed: bool, datagrams: list[tuple[bytes, bool]]
) -> None:
    with ShimHarness(INSTANCE) as h:
        h.run(pack((ARM_OFFBOARD if armed else []) + datagrams))


def test_a_used_nan_body_rate_is_no_setpoint() -> None:
    """Found by the fuzzer: SET_ATTITUDE_TARGET with a NaN rate it says it uses was taken
    as a rates setpoint (NaN = 0); now refused like an infinite one."""
    with ShimHarness(INSTANCE) as h:
        h.run(pack(ARM_OFFBOARD))
        before = h.endpoint.stats["setpoints"]
        for thrust, rates in (
            (0.5, (NAN, 0.0, 0.0)),
            (NAN, (0.0, 0.0, 0.0)),
            (0.5, (0.0, 0.0, math.inf)),
        ):
            msg = MAV.set_attitude_target_encode(0, 1, 1, 128, [1, 0, 0, 0], *rates, thrust)
            assert bad_setpoint(msg)
            h.send(_packed(msg))
        assert h.endpoint.stats["setpoints"] == before
        assert h.endpoint.stats["setpoints_rejected_attitude"] == 3
        h.send(
            _packed(MAV.set_attitude_target_encode(0, 1, 1, 128, [1, 0, 0, 0], 0.1, 0.0, 0.0, 0.5))
        )
        assert h.endpoint.stats["setpoints"] == before + 1
        assert h.answers_heartbeat()


def test_a_bad_quaternion_is_counted_as_rejected_only() -> None:
    with ShimHarness(INSTANCE) as h:
        h.run(pack(ARM_OFFBOARD))
        before = h.endpoint.stats["setpoints"]
        h.send(_packed(MAV.set_attitude_target_encode(0, 1, 1, 7, [0, 0, 0, 0], 0, 0, 0, 0.5)))
        assert h.endpoint.stats["setpoints"] == before
        assert h.endpoint.stats["setpoints_rejected_attitude"] == 1
