"""MAVLink 2 signing in the SITL shim, over real loopback UDP against the real endpoint.

With a key configured the shim must refuse an unsigned COMMAND_LONG, a wrongly signed one,
a captured signed packet replayed byte for byte, and a new stream more than a minute old;
it must obey a correctly signed one and sign what it sends. SETUP_SIGNING sets the key only
where allowed. SITL instances 200-202 (UDP 14740-14742, 14750-14752, 14780-14782,
18770-18772).
"""

from __future__ import annotations

import contextlib
import os
import time
from collections.abc import Iterator
from typing import Any

import pytest
from pymavlink.dialects.v20 import common

from i2s_flight.autopilot.signing import (
    SignedLink,
    SigningKey,
    mavlink_timestamp_now,
)
from sitl.sim import Simulator
from tests.sitl._mav_client import NAN, MavClient, make_sim, running

ARM = common.MAV_CMD_COMPONENT_ARM_DISARM
ACCEPTED = common.MAV_RESULT_ACCEPTED
NO_ACK_WAIT_S = 0.6  # wall seconds of silence that count as "refused" (the shim answers in ms)
KEY = SigningKey(bytes(range(1, 33)), "test key")
OTHER_KEY = SigningKey(bytes(range(101, 133)), "another key")


def _packer(key: SigningKey | None, link_id: int = 0, **kw: Any) -> Any:
    """A MAVLink object that packs as the test GCS (255/190), signed with ``key`` if given."""
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    if key is not None:
        SignedLink(mav, key.with_link_id(link_id), **kw)
    return mav


def _arm_packet(mav: Any, arm: bool = True) -> bytes:
    msg = mav.command_long_encode(1, 1, ARM, 0, 1.0 if arm else 0.0, 0.0, *[NAN] * 5)
    buf: bytes = msg.pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return buf


def _ack(client: MavClient, command: int, timeout_s: float) -> int | None:
    """The COMMAND_ACK result for ``command``, or None when none came (a refusal)."""
    with contextlib.suppress(TimeoutError):
        return int(
            client.recv("COMMAND_ACK", timeout_s, cond=lambda m: m.command == command).result
        )
    return None


@pytest.fixture
def signed_sim() -> Iterator[tuple[Simulator, MavClient]]:
    """A PX4 shim with KEY (SETUP_SIGNING not allowed) and a ground station listening."""
    sim = make_sim(200)
    sim.endpoint.configure_signing(KEY)
    with running(sim) as client:
        yield sim, client


def test_unsigned_and_wrongly_signed_commands_are_refused_signed_ones_obeyed(
    signed_sim: tuple[Simulator, MavClient],
) -> None:
    sim, c = signed_sim
    stats = sim.endpoint.stats
    # 1. Unsigned ARM: no ACK, still disarmed.
    c.conn.write(_arm_packet(_packer(None)))
    assert _ack(c, ARM, NO_ACK_WAIT_S) is None
    assert not sim.commander.armed
    assert stats["signing_refused_unsigned"] == 1
    # An unsigned setpoint is refused as well (everything but RADIO_STATUS is).
    c.conn.write(c.velocity_body(1.0, 0.0, 0.0, 0.0).pack(_packer(None)))
    # 2. ARM signed with another key: no ACK, still disarmed.
    c.conn.write(_arm_packet(_packer(OTHER_KEY)))
    assert _ack(c, ARM, NO_ACK_WAIT_S) is None
    assert not sim.commander.armed
    assert stats["signing_refused_unsigned"] == 2
    assert stats["signing_refused_bad_signature"] == 1
    assert stats["cmd_400"] == 0 and stats["setpoints"] == 0  # nothing reached a handler
    # 3. RADIO_STATUS is let through unsigned (radios inject it and cannot sign).
    c.conn.write(common.MAVLink_radio_status_message(200, 190, 0, 100, 0, 0, 0).pack(_packer(None)))
    # 4. Correctly signed ARM: accepted, armed.
    c.conn.write(_arm_packet(_packer(KEY)))
    assert _ack(c, ARM, 2.0) == ACCEPTED
    assert sim.commander.armed
    assert stats["rx_RADIO_STATUS"] == 1
    assert stats["signing_refused"] == 3


def test_a_replayed_signed_packet_is_refused(signed_sim: tuple[Simulator, MavClient]) -> None:
    sim, c = signed_sim
    mav = _packer(KEY)
    captured = _arm_packet(mav)
    c.conn.write(captured)
    assert _ack(c, ARM, 2.0) == ACCEPTED
    c.conn.write(_arm_packet(mav, arm=False))
    assert _ack(c, ARM, 2.0) == ACCEPTED
    assert not sim.commander.armed
    # The captured ARM again, byte for byte: its timestamp is not newer than the stream's.
    c.conn.write(captured)
    assert _ack(c, ARM, NO_ACK_WAIT_S) is None
    assert not sim.commander.armed
    assert sim.endpoint.stats["signing_refused_replay"] == 1
    # The same bytes on the other (GCS) link: one stream table for both links.
    gcs = sim.endpoint.links[1]
    c.conn.port.sendto(captured, (sim.ports.host, sim.ports.gcs_local))
    time.sleep(0.3)
    assert not sim.commander.armed
    assert sim.endpoint.stats["signing_refused_replay"] == 2, dict(sim.endpoint.stats)
    assert gcs.signing is not None


def test_old_streams_and_forged_future_timestamps(signed_sim: tuple[Simulator, MavClient]) -> None:
    sim, c = signed_sim
    stats = sim.endpoint.stats
    # A new stream (link id 7) signed with the key but two minutes old: refused as stale.
    old = _packer(KEY, link_id=7, initial_timestamp=mavlink_timestamp_now(time.time() - 120))
    c.conn.write(_arm_packet(old))
    assert _ack(c, ARM, NO_ACK_WAIT_S) is None
    assert stats["signing_refused_stale"] == 1 and not sim.commander.armed
    # A forged packet on our stream with a timestamp far ahead must not lock us out
    # (plain pymavlink records that timestamp before it checks the signature).
    mav = _packer(KEY)
    c.conn.write(_arm_packet(mav, arm=False))
    assert _ack(c, ARM, 2.0) == ACCEPTED
    forged = _packer(OTHER_KEY, initial_timestamp=mavlink_timestamp_now() + 10**9)
    c.conn.write(_arm_packet(forged))
    assert _ack(c, ARM, NO_ACK_WAIT_S) is None
    assert stats["signing_refused_bad_signature"] == 1 and not sim.commander.armed
    c.conn.write(_arm_packet(mav))
    assert _ack(c, ARM, 2.0) == ACCEPTED
    assert sim.commander.armed


def test_the_shim_signs_what_it_sends(signed_sim: tuple[Simulator, MavClient]) -> None:
    _, c = signed_sim
    # The packets as they came off the wire, checked by receivers of our own.
    packets = [c.recv(kind, 3.0).get_msgbuf() for kind in ("HEARTBEAT", "LOCAL_POSITION_NED")]
    checker = common.MAVLink(None)
    checker.robust_parsing = True
    link = SignedLink(checker, KEY, sign_outgoing=False)
    wrong = common.MAVLink(None)
    wrong.robust_parsing = True
    wrong_link = SignedLink(wrong, OTHER_KEY, sign_outgoing=False)
    for packet in packets:
        assert packet[2] & common.MAVLINK_IFLAG_SIGNED and packet[-13] == 0  # API link: id 0
        assert [m.get_type() for m in checker.parse_buffer(bytes(packet))] != ["BAD_DATA"]
        assert [m.get_type() for m in wrong.parse_buffer(bytes(packet))] == ["BAD_DATA"]
    assert link.refused_total == 0
    assert wrong_link.refused["bad_signature"] >= 1  # signed with KEY, not any key


def test_setup_signing_only_where_allowed(signed_sim: tuple[Simulator, MavClient]) -> None:
    sim, c = signed_sim
    mav = _packer(KEY)
    # Signed with the current key, but SETUP_SIGNING is not allowed here: ignored.
    msg = mav.setup_signing_encode(1, 1, list(OTHER_KEY.secret), mavlink_timestamp_now())
    c.conn.write(msg.pack(mav))
    time.sleep(0.3)
    assert sim.endpoint.stats["setup_signing_ignored"] == 1
    c.conn.write(_arm_packet(mav))
    assert _ack(c, ARM, 2.0) == ACCEPTED  # KEY still in force


def test_setup_signing_sets_and_clears_the_key_when_allowed() -> None:
    sim = make_sim(201)
    sim.endpoint.configure_signing(None, allow_setup_signing=True)
    c = MavClient(sim.ports.api_remote)
    sim.start()
    try:
        c.heartbeat(timeout_s=5.0)
        plain = _packer(None)
        # 1. No key yet: unsigned commands are obeyed (PX4 without a key).
        c.conn.write(_arm_packet(plain, arm=False))
        assert _ack(c, ARM, 2.0) == ACCEPTED
        # 2. SETUP_SIGNING with KEY: from now on only KEY-signed messages count.
        c.conn.write(plain.setup_signing_encode(1, 1, list(KEY.secret), 0).pack(plain))
        c.said("Signing: key", timeout_s=2.0)
        assert sim.endpoint.signing_key is not None
        assert sim.endpoint.signing_key.secret == KEY.secret
        c.conn.write(_arm_packet(plain))
        assert _ack(c, ARM, NO_ACK_WAIT_S) is None
        mav = _packer(KEY)
        c.conn.write(_arm_packet(mav, arm=False))
        assert _ack(c, ARM, 2.0) == ACCEPTED
        # 3. An unsigned all-zero SETUP_SIGNING cannot switch signing off...
        c.conn.write(plain.setup_signing_encode(1, 1, [0] * 32, 0).pack(plain))
        time.sleep(0.3)
        assert sim.endpoint.signing_key is not None
        # ... a signed one can.
        c.conn.write(mav.setup_signing_encode(1, 1, [0] * 32, 0).pack(mav))
        c.said("Signing: disabled", timeout_s=2.0)
        c.conn.write(_arm_packet(plain, arm=False))
        assert _ack(c, ARM, 2.0) == ACCEPTED
        assert sim.endpoint.stats["setup_signing_set"] == 1
        assert sim.endpoint.stats["setup_signing_disabled"] == 1
    finally:
        c.close()
        sim.stop()
    assert sim.error is None and sim.endpoint.stats["internal_errors"] == 0


def test_sitl_cli_refuses_a_key_file_others_can_read(
    tmp_path: Any, capsys: pytest.CaptureFixture[str]
) -> None:
    """``i2s-flight sitl --mavlink-key-file`` with mode 0644: exit 2, path and mode named."""
    from sitl.runner import run_sitl

    path = tmp_path / "k.hex"
    path.write_text(KEY.secret.hex())
    os.chmod(path, 0o644)
    code = run_sitl(
        world="plain",
        seed=0,
        lockstep=False,
        speed=1.0,
        autopilot="px4",
        instance=202,
        zenoh_endpoint=None,
        camera=None,
        gui=False,
        record=None,
        mavlink_key_file=path,
    )
    assert code == 2
    err = " ".join(capsys.readouterr().err.split())
    assert str(path) in err and "mode 0644" in err, err
