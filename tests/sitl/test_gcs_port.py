"""A ground station on the shim's GCS port (what MAVProxy and QGroundControl ask first):
the full parameter set with its real types, MAVLink FTP refused at once, a truthful
geofence in SYS_STATUS. Real UDP, a pymavlink client listening where a GCS listens."""

from __future__ import annotations

import contextlib
import re
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from sitl.geofence import FENCE_ALT_MAX, FENCE_ALT_MIN, FENCE_CIRCLE, fence_state
from sitl.mavlink_ftp import HEADER, OP_NAK, OP_OPEN_FILE_RO, PAYLOAD_LEN
from sitl.params import ParamStore, ParamType, decode_bytewise, encode_bytewise
from sitl.sim import Simulator
from tests.sitl._mav_client import MavClient, assert_released, make_sim

GEOFENCE = 1 << 20  # MAV_SYS_STATUS_GEOFENCE
INSTANCES = {"px4": 121, "ardupilot": 122}


@contextlib.contextmanager
def _gcs(autopilot: str) -> Iterator[tuple[Simulator, MavClient]]:
    """The shim with a client on its GCS link (``udpin`` on the GCS remote port, as
    ``mavproxy.py --master=udpin:0.0.0.0:14550``), after its first HEARTBEAT."""
    sim = make_sim(INSTANCES[autopilot], autopilot=autopilot)
    dialect = "ardupilotmega" if autopilot == "ardupilot" else "common"
    client = MavClient(sim.ports.gcs_remote, dialect=dialect)
    sim.start()
    try:
        client.heartbeat(timeout_s=5.0)
        yield sim, client
    finally:
        client.close()
        sim.stop()
    assert sim.error is None and sim.endpoint.stats["internal_errors"] == 0
    assert_released(sim.ports)


def _ftp(c: MavClient, seq: int, session: int, opcode: int, data: bytes = b"") -> Any:
    payload = (HEADER.pack(seq, session, opcode, len(data), 0, 0, 0, 0) + data).ljust(
        PAYLOAD_LEN, b"\x00"
    )
    c.send(c.mod.file_transfer_protocol_encode(0, 1, 1, list(payload)))


def _ftp_reply(c: MavClient, timeout_s: float) -> tuple[tuple[int, ...], bytes]:
    m = c.recv("FILE_TRANSFER_PROTOCOL", timeout_s=timeout_s)
    raw = bytes(m.payload)
    return HEADER.unpack_from(raw), raw[HEADER.size :]


def _value(spec_type: ParamType, autopilot: str, wire: float) -> float:
    if autopilot == "px4" and spec_type is ParamType.INT32:
        return float(decode_bytewise(wire))
    return wire


# --- the parameter set -------------------------------------------------------------------------


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_param_request_list_gives_the_full_set_with_real_types(autopilot: str) -> None:
    with _gcs(autopilot) as (sim, c):
        c.send(c.mod.param_request_list_encode(1, 1))
        seen: dict[int, Any] = {}
        deadline = time.monotonic() + 10.0
        while len(seen) < len(sim.params) and time.monotonic() < deadline:
            pv = c.recv("PARAM_VALUE", timeout_s=2.0)
            assert pv.param_index not in seen, f"index {pv.param_index} sent twice"
            seen[pv.param_index] = pv
        assert sorted(seen) == list(range(len(sim.params)))
        table = ParamStore(autopilot)
        for i, pv in seen.items():
            spec = table.spec(table.name_at(i))
            assert pv.param_id == spec.name and pv.param_count == len(table)
            assert pv.param_type == int(spec.type), spec.name
            assert _value(spec.type, autopilot, pv.param_value) == pytest.approx(spec.default)
        by_name = {pv.param_id: pv for pv in seen.values()}
    i8, i16, i32, f = 2, 4, 6, 9
    if autopilot == "px4":
        expected = {
            "COM_DL_LOSS_T": (i32, 10),
            "NAV_RCL_ACT": (i32, 2),
            "COM_FLTMODE1": (i32, -1),
            "COM_OBL_RC_ACT": (i32, 0),
            "COM_OF_LOSS_T": (f, 1.0),
            "GF_ACTION": (i32, 2),
            "GF_MAX_HOR_DIST": (f, 0.0),
            "MPC_XY_VEL_MAX": (f, 12.0),
        }
    else:
        expected = {
            "FLTMODE1": (i8, 0),
            "FLTMODE_CH": (i8, 5),
            "FS_THR_VALUE": (i16, 975),
            "LAND_SPEED": (i16, 50),
            "RTL_ALT": (i32, 1500),
            "ARMING_CHECK": (i32, 1),
            "FENCE_ENABLE": (i8, 0),
            "FENCE_RADIUS": (f, 300.0),
            "GUID_TIMEOUT": (f, 3.0),
        }
    for name, (wire_type, default) in expected.items():
        pv = by_name[name]
        assert pv.param_type == wire_type, name
        assert _value(ParamType(wire_type), autopilot, pv.param_value) == default, name
    assert len(by_name) >= 60  # ground stations' set, not the 15 of before


def test_px4_param_set_of_wrong_type_or_unknown_name_as_px4_answers() -> None:
    with _gcs("px4") as (sim, c):
        # An INT32 parameter sent as REAL32: PX4 refuses it and sends no PARAM_VALUE.
        c.send(c.mod.param_set_encode(1, 1, b"COM_DL_LOSS_T", 20.0, 9))
        assert "COM_DL_LOSS_T" in c.said("[pm] param types mismatch param: COM_DL_LOSS_T")
        with pytest.raises(TimeoutError):
            c.recv("PARAM_VALUE", timeout_s=0.5, cond=lambda p: p.param_id == "COM_DL_LOSS_T")
        assert sim.params.get("COM_DL_LOSS_T") == 10
        # With its own type (bytewise) it is written and echoed.
        c.send(c.mod.param_set_encode(1, 1, b"COM_DL_LOSS_T", encode_bytewise(20), 6))
        pv = c.recv("PARAM_VALUE", cond=lambda p: p.param_id == "COM_DL_LOSS_T")
        assert decode_bytewise(pv.param_value) == 20 and sim.params.get("COM_DL_LOSS_T") == 20
        c.send(c.mod.param_set_encode(1, 1, b"NOT_A_PARAM", 1.0, 9))
        c.said("[pm] unknown param: NOT_A_PARAM")


def test_ardupilot_param_set_casts_any_type_and_ignores_unknown_names() -> None:
    with _gcs("ardupilot") as (sim, c):
        # ArduPilot ignores param_type and casts (AP_Param::set_float): 5.7 -> INT8 5.
        c.send(c.mod.param_set_encode(1, 1, b"DISARM_DELAY", 5.7, 9))
        pv = c.recv("PARAM_VALUE", cond=lambda p: p.param_id == "DISARM_DELAY")
        assert pv.param_value == 5.0 and pv.param_type == 2
        assert sim.params.get("DISARM_DELAY") == 5
        c.drain()
        c.texts.clear()
        c.send(c.mod.param_set_encode(1, 1, b"NOT_A_PARAM", 1.0, 9))
        with pytest.raises(TimeoutError):
            c.recv(["PARAM_VALUE", "STATUSTEXT"], timeout_s=0.7)
        assert sim.endpoint.stats["param_set_rejected"] == 1


# --- MAVLink FTP -------------------------------------------------------------------------------


@pytest.mark.parametrize("autopilot", ["px4", "ardupilot"])
def test_ftp_param_file_refused_at_once_with_the_protocols_nak(autopilot: str) -> None:
    with _gcs(autopilot) as (_, c):
        c.drain()
        t0 = time.monotonic()
        _ftp(c, seq=41, session=3, opcode=OP_OPEN_FILE_RO, data=b"@PARAM/param.pck")
        (seq, session, opcode, size, req_opcode, _, _, _), data = _ftp_reply(c, timeout_s=2.0)
        elapsed_s = time.monotonic() - t0
        assert (seq, session, opcode, size, req_opcode) == (42, 3, OP_NAK, 1, OP_OPEN_FILE_RO)
        assert data[0] == 10  # FileNotFound: the client falls back to PARAM_REQUEST_LIST
        assert elapsed_s < 0.5, f"FTP NAK after {elapsed_s:.3f} s"
        # TerminateSession is acknowledged; an unknown opcode is UnknownCommand.
        _ftp(c, seq=42, session=3, opcode=1)
        (seq, _, opcode, _, req_opcode, _, _, _), _ = _ftp_reply(c, timeout_s=2.0)
        assert (seq, opcode, req_opcode) == (43, 128, 1)
        _ftp(c, seq=43, session=3, opcode=99)
        (_, _, opcode, _, req_opcode, _, _, _), data = _ftp_reply(c, timeout_s=2.0)
        assert (opcode, req_opcode, data[0]) == (OP_NAK, 99, 7)


def test_pymavlinks_ftp_client_reads_the_nak_as_file_not_found() -> None:
    """pymavlink's own MAVFTP client (the one MAVProxy's ftp module and parameter download
    are built on) gets FileNotFound, not a timeout, for ArduPilot's parameter file. Its
    synchronous wait returns only after its idle detection; the NAK itself is immediate."""
    from pymavlink.mavftp import MAVFTP, FtpError

    with _gcs("ardupilot") as (sim, c):
        ftp = MAVFTP(c.conn, 1, 1)
        ftp.ftp_settings.idle_detection_time = 1.2  # its default 3.7 s only slows the test
        assert ftp.cmd_get(["@PARAM/param.pck", "-"], callback=lambda fh: None).error_code == 0
        ret = ftp.process_ftp_reply("OpenFileRO", timeout=5)
        assert ret.error_code == FtpError.FileNotFound
        assert sim.endpoint.stats["ftp_nak"] == 1


# --- geofence ----------------------------------------------------------------------------------


def _sys_status(c: MavClient) -> Any:
    c.drain()
    return c.recv("SYS_STATUS", timeout_s=3.0)


def _bits(s: Any) -> tuple[bool, bool, bool]:
    return (
        bool(s.onboard_control_sensors_present & GEOFENCE),
        bool(s.onboard_control_sensors_enabled & GEOFENCE),
        bool(s.onboard_control_sensors_health & GEOFENCE),
    )


def test_ardupilot_fence_at_home_is_not_breached_and_a_real_breach_shows() -> None:
    with _gcs("ardupilot") as (_, c):
        c.send(c.mod.request_data_stream_encode(1, 1, 0, 4, 1))  # as MAVProxy asks
        # FENCE_TYPE 7 is configured, FENCE_ENABLE 0: present, not enabled, healthy.
        assert _bits(_sys_status(c)) == (True, False, True)
        c.send(c.mod.param_set_encode(1, 1, b"FENCE_ENABLE", 1, 2))
        c.recv("PARAM_VALUE", cond=lambda p: p.param_id == "FENCE_ENABLE")
        assert _bits(_sys_status(c)) == (True, True, True)  # at home: inside
        # A minimum-altitude fence 5 m up: a vehicle on the ground is outside it.
        c.send(c.mod.param_set_encode(1, 1, b"FENCE_TYPE", 15, 2))
        c.send(c.mod.param_set_encode(1, 1, b"FENCE_ALT_MIN", 5.0, 9))
        c.recv("PARAM_VALUE", cond=lambda p: p.param_id == "FENCE_ALT_MIN")
        assert _bits(_sys_status(c)) == (True, True, False)


def test_px4_fence_reported_only_when_configured_and_never_breached_at_home() -> None:
    with _gcs("px4") as (_, c):
        assert _bits(_sys_status(c)) == (False, False, True)
        c.send(c.mod.param_set_encode(1, 1, b"GF_MAX_HOR_DIST", 50.0, 9))
        c.recv("PARAM_VALUE", cond=lambda p: p.param_id == "GF_MAX_HOR_DIST")
        assert _bits(_sys_status(c)) == (True, True, True)


def test_fence_state_breaches_only_outside() -> None:
    ap = ParamStore("ardupilot", {"FENCE_ENABLE": 1, "FENCE_TYPE": 15, "FENCE_ALT_MIN": -10})
    assert fence_state(ap, 0.0, 0.0, 0.0).breached == 0
    assert fence_state(ap, 0.0, 0.0, 100.0).breached == FENCE_ALT_MAX
    assert fence_state(ap, 200.0, 250.0, 3.0).breached == FENCE_CIRCLE
    assert fence_state(ap, 0.0, 0.0, -11.0).breached == FENCE_ALT_MIN
    off = ParamStore("ardupilot")
    assert fence_state(off, 1000.0, 0.0, 500.0).breached == 0  # FENCE_ENABLE 0: never
    report_only = ParamStore("ardupilot", {"FENCE_ENABLE": 1, "FENCE_ACTION": 0})
    s = fence_state(report_only, 0.0, 0.0, 200.0)
    assert s.present and not s.enabled and s.breached == FENCE_ALT_MAX
    px4 = ParamStore("px4", {"GF_MAX_HOR_DIST": 20.0, "GF_MAX_VER_DIST": 10.0})
    assert fence_state(px4, 10.0, 10.0, 5.0).breached == 0
    assert fence_state(px4, 20.0, 5.0, 11.0).breached == FENCE_CIRCLE | FENCE_ALT_MAX
    assert not fence_state(ParamStore("px4"), 1e4, 0.0, 1e3).present


def test_tables_hold_what_ground_stations_read() -> None:
    px4, ap = ParamStore("px4"), ParamStore("ardupilot")
    for name in (
        *(f"COM_FLTMODE{i}" for i in range(1, 7)),
        "NAV_RCL_ACT",
        "NAV_DLL_ACT",
        "COM_OBL_RC_ACT",
        "COM_OF_LOSS_T",
        "GF_ACTION",
        "GF_MAX_HOR_DIST",
        "GF_MAX_VER_DIST",
        "MIS_TAKEOFF_ALT",
    ):
        assert name in px4, name
    for name in (
        *(f"FLTMODE{i}" for i in range(1, 7)),
        "FLTMODE_CH",
        "FS_THR_ENABLE",
        "FS_GCS_ENABLE",
        "FS_EKF_ACTION",
        "FENCE_ENABLE",
        "FENCE_TYPE",
        "FENCE_ACTION",
        "GUID_TIMEOUT",
        "WPNAV_SPEED",
        "ARMING_CHECK",
    ):
        assert name in ap, name
    for store in (px4, ap):
        names = [n for n, _ in store.items()]
        assert len(names) == len(set(names))


def test_docs_parameters_section_matches_the_tables() -> None:
    """docs/sitl.md says how many parameters each dialect serves and lists the ones the
    shim acts on: the count must be the tables' and every listed name must exist."""
    doc = (Path(__file__).parents[2] / "docs" / "sitl.md").read_text(encoding="utf-8")
    section = doc[doc.index("## Parameters") : doc.index("## How faithful")]
    px4, ap = ParamStore("px4"), ParamStore("ardupilot")
    assert f"{len(px4)} in the px4 dialect, {len(ap)} in the ardupilot dialect" in section
    px4_part, ap_part = section.split("**ardupilot**")
    for store, part in ((px4, px4_part.split("**px4**")[1]), (ap, ap_part)):
        names = re.findall(r"^\| `([A-Z0-9_]+)` \| ([^|]+) \|", part, flags=re.M)
        assert names, "no parameter rows found"
        for name, default in names:
            assert float(default) == pytest.approx(store.spec(name).default), name
