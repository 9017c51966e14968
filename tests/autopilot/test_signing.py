"""MAVLink 2 signing on the app side: keys (files, modes, the environment, the CLI), the
fixes over pymavlink, and the pymavlink backend flying signed against the real SITL shim
over loopback UDP. SITL instances 203-206 (UDP 14743-14745, 14753-14755, 14783-14785,
18773-18775).
"""

from __future__ import annotations

import base64
import os
import stat
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from pymavlink.dialects.v20 import common
from typer.testing import CliRunner

from i2s_flight.autopilot import ConnectionTimeout, open_autopilot
from i2s_flight.autopilot.signing import (
    KEY_ENV,
    SignedLink,
    SigningKey,
    SigningKeyError,
    load_key_env,
    load_key_file,
    mavlink_timestamp_now,
    resolve_key,
    write_key_file,
)

SECRET = bytes(range(1, 33))
KEY = SigningKey(SECRET, "test key")
OTHER_KEY = SigningKey(bytes(range(101, 133)), "another key")


def _key_file(tmp_path: Path, content: bytes, mode: int, name: str = "k") -> Path:
    path = tmp_path / name
    path.write_bytes(content)
    os.chmod(path, mode)
    return path


# --- keys -------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", [0o644, 0o640, 0o604, 0o660, 0o606])
def test_a_key_file_others_can_access_is_refused_naming_path_and_mode(
    tmp_path: Path, mode: int
) -> None:
    path = _key_file(tmp_path, SECRET.hex().encode(), mode)
    with pytest.raises(SigningKeyError) as e:
        load_key_file(path)
    assert str(path) in str(e.value) and f"mode {mode:04o}" in str(e.value)


@pytest.mark.parametrize(
    "content",
    [
        SECRET.hex().encode(),
        SECRET.hex().upper().encode() + b"\n",
        base64.b64encode(SECRET) + b"\n",
        SECRET,  # raw bytes
        SECRET + (12345).to_bytes(8, "little"),  # PX4's key store: key, then the timestamp
    ],
    ids=["hex", "hex-upper", "base64", "raw", "px4-store"],
)
@pytest.mark.parametrize("mode", [0o600, 0o400])
def test_key_file_formats_at_owner_only_modes(tmp_path: Path, content: bytes, mode: int) -> None:
    key = load_key_file(_key_file(tmp_path, content, mode), link_id=3)
    assert key.secret == SECRET and key.link_id == 3
    assert SECRET.hex() not in repr(key) and str(list(SECRET)) not in repr(key)


@pytest.mark.parametrize(
    "content", [b"", b"abc", SECRET.hex()[:-2].encode(), bytes(32).hex().encode()]
)
def test_malformed_or_zero_keys_are_refused(tmp_path: Path, content: bytes) -> None:
    with pytest.raises(SigningKeyError, match="key"):
        load_key_file(_key_file(tmp_path, content, 0o600))


def test_key_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(KEY_ENV, SECRET.hex())
    assert load_key_env().secret == SECRET
    monkeypatch.setenv("MY_KEY", base64.b64encode(SECRET).decode())
    assert resolve_key(key_env="MY_KEY").secret == SECRET  # type: ignore[union-attr]
    monkeypatch.delenv("MY_KEY")
    with pytest.raises(SigningKeyError, match=r"\$MY_KEY: not set"):
        load_key_env("MY_KEY")
    monkeypatch.setenv("MY_KEY", "not a key")
    with pytest.raises(SigningKeyError, match=r"\$MY_KEY"):
        load_key_env("MY_KEY")
    assert resolve_key() is None
    with pytest.raises(SigningKeyError, match="not both"):
        resolve_key(key_file="x", key_env="MY_KEY")


def test_keys_mavlink_command_writes_a_0600_key_and_never_overwrites(tmp_path: Path) -> None:
    from i2s_flight.app.cli import app

    out = tmp_path / "mavlink.key"
    runner = CliRunner()
    result = runner.invoke(app, ["keys", "mavlink", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert stat.S_IMODE(out.stat().st_mode) == 0o600
    key = load_key_file(out)
    assert key.fingerprint in result.output and key.secret.hex() not in result.output
    again = runner.invoke(app, ["keys", "mavlink", "--out", str(out)])
    assert again.exit_code == 2 and "exists" in again.output
    assert load_key_file(out).secret == key.secret
    assert runner.invoke(app, ["keys", "mavlink", "--out", str(out), "--force"]).exit_code == 0
    assert load_key_file(out).secret != key.secret  # a new random key
    os.chmod(out, 0o644)
    write_key_file(out, SECRET, overwrite=True)  # an overwrite tightens the mode again
    assert stat.S_IMODE(out.stat().st_mode) == 0o600


# --- what SignedLink adds to pymavlink ------------------------------------------------------


def _command(mav: Any) -> bytes:
    buf: bytes = mav.command_long_encode(1, 1, 400, 0, 0, 0, 0, 0, 0, 0, 0).pack(mav)
    mav.seq = (mav.seq + 1) % 256
    return buf


def _signed(key: SigningKey, **kw: Any) -> Any:
    mav = common.MAVLink(None, srcSystem=255, srcComponent=190)
    SignedLink(mav, key, **kw)
    return mav


def _receiver(fixed: bool) -> Any:
    rx = common.MAVLink(None, srcSystem=1, srcComponent=1)
    rx.robust_parsing = True
    if fixed:
        SignedLink(rx, KEY, sign_outgoing=False)
    else:  # pymavlink alone, set up the way its docs say
        rx.signing.secret_key = KEY.secret
        rx.signing.timestamp = mavlink_timestamp_now()
        rx.signing.allow_unsigned_callback = lambda _mav, _msg_id: False
    return rx


@pytest.mark.parametrize("fixed", [False, True], ids=["pymavlink", "SignedLink"])
def test_a_forged_future_timestamp_locks_out_only_plain_pymavlink(fixed: bool) -> None:
    good = _signed(KEY)
    forged = _signed(OTHER_KEY, initial_timestamp=mavlink_timestamp_now() + 10**9)
    rx = _receiver(fixed)
    assert rx.parse_buffer(_command(good))[0].get_type() == "COMMAND_LONG"
    assert rx.parse_buffer(_command(forged))[0].get_type() == "BAD_DATA"
    after = rx.parse_buffer(_command(good))[0].get_type()
    assert after == ("COMMAND_LONG" if fixed else "BAD_DATA")


def test_refusals_are_counted_by_reason_and_tick_follows_the_clock() -> None:
    rx = _receiver(fixed=True)
    link = SignedLink(rx, KEY, sign_outgoing=False)
    plain = common.MAVLink(None, srcSystem=255, srcComponent=190)
    good = _signed(KEY)
    captured = _command(good)
    rx.parse_buffer(captured)
    rx.parse_buffer(captured)  # replay
    rx.parse_buffer(_command(plain))  # unsigned
    rx.parse_buffer(_command(_signed(OTHER_KEY)))  # bad signature (new stream)
    old = _signed(KEY.with_link_id(9), initial_timestamp=mavlink_timestamp_now() - 12_000_000)
    rx.parse_buffer(_command(old))  # two minutes old, new stream
    assert dict(link.refused) == {"replay": 1, "unsigned": 1, "bad_signature": 1, "stale": 1}
    tx = _signed(KEY, initial_timestamp=mavlink_timestamp_now(time.time() - 30))
    SignedLink(tx, KEY, initial_timestamp=0).tick()
    assert abs(tx.signing.timestamp - mavlink_timestamp_now()) < 100_000  # within 1 s


def test_a_wrong_key_reads_as_a_bad_signature_even_from_a_lagging_signing_clock() -> None:
    """Issue 16 #9: ArduCopter's signing clock lagged the wall clock by 10-97 s, and a
    wrong key showed up as "stale" refusals, which sent the user after clocks, not keys."""
    rx = _receiver(fixed=True)
    link = SignedLink(rx, KEY, sign_outgoing=False)
    lagging = mavlink_timestamp_now() - 9_000_000  # 90 s behind (10 us units)
    rx.parse_buffer(_command(_signed(OTHER_KEY, initial_timestamp=lagging)))
    rx.parse_buffer(_command(_signed(KEY.with_link_id(9), initial_timestamp=lagging)))
    assert dict(link.refused) == {"bad_signature": 1, "stale": 1}


# --- the backends -------------------------------------------------------------------------


def test_mavsdk_refuses_a_signing_key_naming_the_mavlink_backend() -> None:
    pytest.importorskip("mavsdk")
    with pytest.raises(ValueError, match="autopilot: mavlink"):
        open_autopilot("mavsdk", "udpin://0.0.0.0:14743", signing=KEY)


@pytest.fixture
def sim(request: pytest.FixtureRequest) -> Iterator[Any]:
    """A PX4 shim (instance and key from the test's parameter) at 4x real time."""
    sim_mod = pytest.importorskip("sitl.sim", reason="the SITL shim (pybullet) is not importable")
    instance, key, *autopilot = request.param
    cfg = sim_mod.SimConfig(
        world="plain",
        instance=instance,
        speed=4.0,
        camera=None,
        zenoh_endpoint=None,
        autopilot=autopilot[0] if autopilot else "px4",
    )
    s = sim_mod.Simulator(cfg)  # not `with`: that starts the loop before the key is set
    s.endpoint.configure_signing(key)
    s.start()
    try:
        yield s
    finally:
        s.stop()
    assert s.error is None, f"simulator loop died: {s.error!r}"


@pytest.mark.parametrize("sim", [(203, KEY)], indirect=True)
async def test_a_short_signed_flight(sim: Any) -> None:
    """arm, take off, land with everything signed; the shim refused nothing."""
    ap = open_autopilot("mavlink", sim.ports.api_url, signing=KEY.with_link_id(2))
    try:
        await ap.connect(timeout_s=5.0)
        await ap.wait_ready(timeout_s=10.0)
        await ap.arm()
        await ap.takeoff(1.0, timeout_s=20.0)
        assert ap.telemetry().in_air and abs(ap.telemetry().height_m - 1.0) < 0.25
        await ap.land(timeout_s=30.0)
        assert not ap.telemetry().armed
    finally:
        await ap.close()
    stats = sim.endpoint.stats
    assert stats["signing_refused"] == 0, dict(stats)
    assert stats["cmd_400"] >= 1 and stats["cmd_22"] >= 1 and stats["cmd_21"] >= 1
    api = sim.endpoint.links[0].mav.signing
    assert api.goodsig_count >= stats["rx_packets"] > 0  # every message came signed, and good
    assert (2, 245, 190) in api.stream_timestamps  # our link id, sysid, compid
    assert ap.signing_refused == {}  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("sim", "reason"),
    [((204, None), "unsigned"), ((205, OTHER_KEY), "bad_signature")],
    indirect=["sim"],
    ids=["vehicle-unsigned", "vehicle-other-key"],
)
async def test_the_app_refuses_an_autopilot_that_does_not_sign_with_its_key(
    sim: Any, reason: str
) -> None:
    """No HEARTBEAT counts unless signed with our key: the connection times out."""
    ap = open_autopilot("mavlink", sim.ports.api_url, signing=KEY)
    try:
        with pytest.raises(ConnectionTimeout) as err:
            await ap.connect(timeout_s=1.0)
    finally:
        await ap.close()
    # The error says what the refusals mean (issue 16 #9), not only that nothing came.
    hint = {"unsigned": "the autopilot does not sign", "bad_signature": "signed with another key"}
    assert f"refused for their signature ({reason} " in str(err.value), err.value
    assert hint[reason] in str(err.value), err.value
    refused = ap.signing_refused  # type: ignore[attr-defined]
    assert refused.get(reason, 0) > 10, refused  # the telemetry streams, all dropped
    assert sim.endpoint.stats["cmd_400"] == 0


@pytest.mark.parametrize("sim", [(206, KEY, "ardupilot")], indirect=True)
async def test_an_unsigned_app_on_a_signing_vehicle_is_told_why_nothing_answers(sim: Any) -> None:
    """Issue 16 #9: an unsigned app on an ArduCopter port that refuses unsigned input heard
    the HEARTBEATs, got no answer to anything it asked (ArduCopter streams nothing unasked)
    and said only "no HOME_POSITION yet". (A real ArduCopter takes unsigned input on its
    first port whatever the key; the shim refuses it on every port once keyed.)"""
    from i2s_flight.autopilot.base import NotReady

    ap = open_autopilot("mavlink", sim.ports.api_url)  # no key
    try:
        await ap.connect(timeout_s=5.0)
        with pytest.raises(NotReady) as err:
            await ap.wait_ready(timeout_s=1.5)
    finally:
        await ap.close()
    assert "no HOME_POSITION yet" in err.value.reasons
    assert any("signs its messages" in r and "vehicle.signing" in r for r in err.value.reasons)
    assert sim.endpoint.stats["signing_refused"] > 0  # it did refuse what we sent
