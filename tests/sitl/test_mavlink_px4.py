"""The PX4 endpoint through pymavlink over real loopback UDP.

Instances 63-66 (ports 14603-14606, 14613-14616, 14643-14646, 18633-18636); 60-62 are avoided
because their api_local ports are the remote ports of tests/autopilot's instances 100-102.
"""

from __future__ import annotations

import math
import socket
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from sitl.mavlink_px4 import MavlinkPorts
from sitl.params import ParamStore, decode_bytewise, encode_bytewise
from sitl.sim import Simulator
from tests.sitl._mav_client import NAN, MavClient, make_sim, running

MAV_RESULT_ACCEPTED, MAV_RESULT_TEMPORARILY_REJECTED, MAV_RESULT_DENIED, MAV_RESULT_UNSUPPORTED = (
    0,
    1,
    2,
    3,
)


@pytest.fixture
def px4(request: pytest.FixtureRequest) -> Iterator[tuple[Simulator, MavClient]]:
    instance = request.param
    sim = make_sim(instance)
    with running(sim) as client:
        yield sim, client


def _alt(client: MavClient) -> float:
    return -float(client.position().z)


# --- ports ---------------------------------------------------------------------------------


def test_ports_for_instance_offset_every_port() -> None:
    p = MavlinkPorts.for_instance(61)
    assert (p.api_local, p.api_remote, p.gcs_local, p.gcs_remote) == (14641, 14601, 18631, 14611)
    assert MavlinkPorts() == MavlinkPorts.for_instance(0)
    with pytest.raises(ValueError, match="instance"):
        MavlinkPorts.for_instance(-1)


# --- heartbeat, discovery, telemetry -----------------------------------------------------------


@pytest.mark.parametrize("px4", [63], indirect=True)
def test_heartbeat_and_telemetry_look_like_px4(px4: tuple[Simulator, MavClient]) -> None:
    sim, c = px4
    hb = c.heartbeat()
    assert (hb.type, hb.autopilot) == (2, 12)
    assert hb.base_mode & 1 and not hb.base_mode & 128
    assert c.custom_mode(hb) == (4, 3)  # AUTO.LOITER
    # HEARTBEAT is on the wall clock (~1 Hz) even at speed 4.
    t0 = time.monotonic()
    c.heartbeat()
    c.heartbeat()
    assert 1.2 < time.monotonic() - t0 < 3.0
    ss = c.recv("SYS_STATUS")
    for bit in (1, 2, 4, 32):
        assert ss.onboard_control_sensors_health & bit and ss.onboard_control_sensors_present & bit
    assert ss.onboard_control_sensors_health & 0x10000000  # armable
    assert c.recv("EXTENDED_SYS_STATE").landed_state == 1
    home = c.recv("HOME_POSITION", timeout_s=6.0)
    assert abs(home.latitude * 1e-7 - 47.397742) < 1e-6
    gp = c.recv("GLOBAL_POSITION_INT")
    assert abs(gp.relative_alt) < 50 and abs(gp.alt - 488000) < 100
    st = c.recv("SYSTEM_TIME")
    assert abs(st.time_boot_ms * 1e-3 - sim.t_s) < 1.0  # sim time, not wall time
    # Telemetry runs on sim time: LOCAL_POSITION_NED at ~30 Hz of sim time (~120/s of wall at x4).
    first = c.position()
    n, t0 = 0, time.monotonic()
    while time.monotonic() - t0 < 1.0:
        last = c.recv("LOCAL_POSITION_NED")
        n += 1
    sim_s = (last.time_boot_ms - first.time_boot_ms) * 1e-3
    assert 25.0 < n / sim_s < 35.0, f"{n} messages in {sim_s:.2f} s of sim time"
    assert sim_s > 2.0  # sim time ran faster than the wall clock
    c.send(c.mod.ping_encode(1234, 7, 0, 0))
    ping = c.recv("PING", cond=lambda m: m.seq == 7)
    assert ping.time_usec == 1234 and ping.target_system == 255


@pytest.mark.parametrize("px4", [64], indirect=True)
def test_request_message_interval_and_unsupported(px4: tuple[Simulator, MavClient]) -> None:
    _, c = px4
    m = c.m
    assert c.command(m.MAV_CMD_REQUEST_MESSAGE, 148) == MAV_RESULT_ACCEPTED
    av = c.recv("AUTOPILOT_VERSION")
    need = (
        m.MAV_PROTOCOL_CAPABILITY_MISSION_INT
        | m.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
        | m.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
        | m.MAV_PROTOCOL_CAPABILITY_MAVLINK2
        | m.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    )
    assert av.capabilities & need == need
    assert c.command(m.MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, 1) == MAV_RESULT_ACCEPTED
    c.recv("AUTOPILOT_VERSION")
    assert c.command(m.MAV_CMD_REQUEST_MESSAGE, 242) == MAV_RESULT_ACCEPTED
    c.recv("HOME_POSITION", timeout_s=1.0)
    assert c.command(m.MAV_CMD_REQUEST_MESSAGE, 9999) == MAV_RESULT_DENIED
    # EXTENDED_SYS_STATE off, then 1 s of sim time (~4 per wall second at speed 4).
    assert c.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, 245, -1) == MAV_RESULT_ACCEPTED
    time.sleep(0.3)
    while c.conn.recv_match(blocking=False) is not None:
        pass
    with pytest.raises(TimeoutError):
        c.recv("EXTENDED_SYS_STATE", timeout_s=0.6)
    assert c.command(m.MAV_CMD_SET_MESSAGE_INTERVAL, 245, 1_000_000) == MAV_RESULT_ACCEPTED
    n, t0 = 0, time.monotonic()
    while time.monotonic() - t0 < 1.5:
        try:
            c.recv("EXTENDED_SYS_STATE", timeout_s=0.5)
            n += 1
        except TimeoutError:
            break
    assert 3 <= n <= 10
    assert c.command(m.MAV_CMD_GET_MESSAGE_INTERVAL, 245) == MAV_RESULT_ACCEPTED
    assert c.recv("MESSAGE_INTERVAL").interval_us == 1_000_000
    # An unknown command: UNSUPPORTED, from 1/1 to us (checked in MavClient.command).
    assert c.command(31999) == MAV_RESULT_UNSUPPORTED
    # COMMAND_INT is handled the same way.
    assert c.command(m.MAV_CMD_REQUEST_MESSAGE, 148, use_int=True) == MAV_RESULT_ACCEPTED


# --- parameters ------------------------------------------------------------------------------


def test_param_store_types_ranges_and_bytewise() -> None:
    ps = ParamStore("px4")
    assert ps.get("MIS_TAKEOFF_ALT") == pytest.approx(2.5)
    assert ps.get("COM_OBL_RC_ACT") == 0 and isinstance(ps.get("COM_OBL_RC_ACT"), int)
    assert ps.index_of("MIS_TAKEOFF_ALT") == 0 and ps.name_at(0) == "MIS_TAKEOFF_ALT"
    assert ps.set("COM_OBL_RC_ACT", 4) == 4
    with pytest.raises(ValueError, match=r"COM_OBL_RC_ACT.*9.*\[0, 7\]"):
        ps.set("COM_OBL_RC_ACT", 9)
    with pytest.raises(ValueError, match="not an integer"):
        ps.set("COM_OBL_RC_ACT", 2.5)
    with pytest.raises(ValueError, match="not finite"):
        ps.set("MIS_TAKEOFF_ALT", math.nan)
    with pytest.raises(KeyError, match="NOPE"):
        ps.get("NOPE")
    for v in (0, 1, 7, -1, 4001, 2**31 - 1):
        assert decode_bytewise(encode_bytewise(v)) == v
    assert ps.setting("takeoff_speed_m_s") == pytest.approx(1.5)
    ap = ParamStore("ardupilot")
    assert ap.setting("takeoff_speed_m_s") == pytest.approx(2.5)  # WPNAV_SPEED_UP 250 cm/s
    assert ap.get("GUID_TIMEOUT") == pytest.approx(3.0)
    assert [n for n, _ in ps.items()][: len(ps)] == [ps.name_at(i) for i in range(len(ps))]


@pytest.mark.parametrize("px4", [65], indirect=True)
def test_params_over_mavlink_read_set_and_bad_set(px4: tuple[Simulator, MavClient]) -> None:
    sim, c = px4
    c.send(c.mod.param_request_list_encode(1, 1))
    seen: dict[str, Any] = {}
    while len(seen) < len(sim.params):
        pv = c.recv("PARAM_VALUE")
        seen[pv.param_id] = pv
    assert seen["MIS_TAKEOFF_ALT"].param_value == pytest.approx(2.5)
    assert seen["MIS_TAKEOFF_ALT"].param_count == len(sim.params)
    obl = seen["COM_OBL_RC_ACT"]
    assert obl.param_type == 6 and decode_bytewise(obl.param_value) == 0  # INT32, bytewise
    # Read by name and by index.
    c.send(c.mod.param_request_read_encode(1, 1, b"MPC_TKO_SPEED", -1))
    assert c.recv(
        "PARAM_VALUE", cond=lambda m: m.param_id == "MPC_TKO_SPEED"
    ).param_value == pytest.approx(1.5)
    c.send(c.mod.param_request_read_encode(1, 1, b"", 0))
    assert c.recv("PARAM_VALUE").param_index == 0
    # Set a REAL32 and a bytewise INT32.
    c.send(c.mod.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 3.0, 9))
    assert c.recv(
        "PARAM_VALUE", cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT"
    ).param_value == pytest.approx(3.0)
    c.send(c.mod.param_set_encode(1, 1, b"COM_OBL_RC_ACT", encode_bytewise(4), 6))
    pv = c.recv("PARAM_VALUE", cond=lambda m: m.param_id == "COM_OBL_RC_ACT")
    assert decode_bytewise(pv.param_value) == 4
    # Out of range: the old value stays, is echoed, and a STATUSTEXT names the problem.
    c.send(c.mod.param_set_encode(1, 1, b"COM_OBL_RC_ACT", encode_bytewise(42), 6))
    pv = c.recv("PARAM_VALUE", cond=lambda m: m.param_id == "COM_OBL_RC_ACT")
    assert decode_bytewise(pv.param_value) == 4
    assert c.said("COM_OBL_RC_ACT: 42 outside [0, 7]")
    c.send(c.mod.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 500.0, 9))
    assert c.recv(
        "PARAM_VALUE", cond=lambda m: m.param_id == "MIS_TAKEOFF_ALT"
    ).param_value == pytest.approx(3.0)
    assert sim.params.get("MIS_TAKEOFF_ALT") == pytest.approx(3.0)
    assert sim.params.get("COM_OBL_RC_ACT") == 4
    c.send(c.mod.param_set_encode(1, 1, b"NOT_A_PARAM", 1.0, 9))
    c.said("NOT_A_PARAM")
    assert sim.endpoint.stats["param_set_rejected"] == 3


# --- a whole flight ----------------------------------------------------------------------------


@pytest.mark.parametrize("px4", [66], indirect=True)
def test_pymavlink_flight_arm_takeoff_offboard_body_velocity_land_disarm(
    px4: tuple[Simulator, MavClient],
) -> None:
    sim, c = px4
    m = c.m
    # 1. Arm: the next heartbeat shows SAFETY_ARMED.
    assert c.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0) == MAV_RESULT_ACCEPTED
    assert c.heartbeat().base_mode & 128
    # 2. Takeoff (params NaN as PX4 clients send): AUTO.TAKEOFF, then AUTO.LOITER at 2.5 m.
    assert c.command(m.MAV_CMD_NAV_TAKEOFF) == MAV_RESULT_ACCEPTED
    assert c.custom_mode(c.heartbeat()) in ((4, 2), (4, 3))
    c.wait("EXTENDED_SYS_STATE", lambda e: e.landed_state == 2, timeout_s=6.0)
    c.wait("HEARTBEAT", lambda h: c.custom_mode(h) == (4, 3), timeout_s=6.0)
    time.sleep(0.5)
    assert abs(_alt(c) - 2.5) < 0.2
    # 3. OFFBOARD without a stream: ACCEPTED and nothing changes (the real PX4 v1.18); with
    # one it is entered and the next heartbeat shows it.
    assert c.set_mode_px4(6) == MAV_RESULT_ACCEPTED
    c.said("Switching to Offboard is currently not available")
    assert c.custom_mode(c.fresh("HEARTBEAT")) == (4, 3)
    hold = c.velocity_body(0.0, 0.0, 0.0, 0.0)
    c.start_stream(lambda: hold, 20.0)
    time.sleep(0.3)
    assert c.set_mode_px4(6) == MAV_RESULT_ACCEPTED
    assert c.custom_mode(c.heartbeat()) == (6, 0)
    # 4. Body velocity 1 m/s forward for 3 s of sim time, then zero: 3 m along the heading.
    yaw0 = float(c.fresh("ATTITUDE").yaw)
    p0 = c.position()
    c.run_for_sim_s(c.velocity_body(1.0, 0.0, 0.0, 0.0), 3.0, then=hold)
    time.sleep(1.5)  # ~6 s of sim time to settle
    p1 = c.position()
    d = np.array([p1.x - p0.x, p1.y - p0.y])
    along = float(d @ np.array([math.cos(yaw0), math.sin(yaw0)]))
    across = float(d @ np.array([-math.sin(yaw0), math.cos(yaw0)]))
    print(
        f"pymavlink: takeoff alt {-p0.z:.3f} m; 1 m/s x 3 s -> {along:.3f} m along, {across:.3f} across"
    )
    assert abs(along - 3.0) < 0.3, f"moved {along:.2f} m along the heading, expected 3"
    assert abs(across) < 0.3 and abs(p1.z - p0.z) < 0.3
    # 5. Yaw rate 0.5 rad/s for 2 s of sim time turns the heading by ~1 rad.
    c.run_for_sim_s(c.velocity_body(0.0, 0.0, 0.0, 0.5), 2.0, then=hold)
    time.sleep(1.0)
    dyaw = (float(c.fresh("ATTITUDE").yaw) - yaw0 + math.pi) % (2 * math.pi) - math.pi
    print(f"pymavlink: 0.5 rad/s x 2 s -> heading {dyaw:.3f} rad")
    assert 0.8 < dyaw < 1.2, f"heading turned {dyaw:.2f} rad, expected ~1.0"
    # 6. Land; PX4 disarms COM_DISARM_LAND (2 s sim) after touchdown and goes back to the
    # last mode the user chose, OFFBOARD (not Hold).
    assert c.command(m.MAV_CMD_NAV_LAND) == MAV_RESULT_ACCEPTED
    c.stop_stream()
    c.wait("EXTENDED_SYS_STATE", lambda e: e.landed_state == 4, timeout_s=3.0)
    c.wait("EXTENDED_SYS_STATE", lambda e: e.landed_state == 1, timeout_s=8.0)
    c.wait("HEARTBEAT", lambda h: not h.base_mode & 128, timeout_s=4.0)
    back_to_hold = [x for x in sim.commander.mode_log if x.reason == "disarmed"]
    assert back_to_hold and back_to_hold[-1].t_s - sim.commander.t_landed_s == pytest.approx(
        2.0, abs=0.05
    )
    assert c.custom_mode(c.heartbeat()) == (6, 0)
    assert abs(_alt(c)) < 0.05


@pytest.mark.parametrize("px4", [63], indirect=True)
def test_preflight_auto_disarm_and_arm_checks(px4: tuple[Simulator, MavClient]) -> None:
    sim, c = px4
    m = c.m
    assert c.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0) == MAV_RESULT_ACCEPTED
    t_armed = sim.t_s
    c.wait("HEARTBEAT", lambda h: not h.base_mode & 128, timeout_s=5.0)  # 10 s sim ~ 2.5 s wall
    assert 9.5 < sim.t_s - t_armed < 12.5
    assert "no takeoff" in c.said("auto disarm")
    # Land mode refuses arming; forced arm (21196) overrides.
    assert c.set_mode_px4(4, 6) == MAV_RESULT_ACCEPTED
    assert c.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0) == MAV_RESULT_DENIED
    assert c.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, 21196) == MAV_RESULT_ACCEPTED
    assert c.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0) == MAV_RESULT_ACCEPTED
    # Manual modes need RC: rejected. Unknown PX4 modes (AUTO.MISSION): denied.
    assert c.set_mode_px4(3) == MAV_RESULT_TEMPORARILY_REJECTED
    assert c.set_mode_px4(4, 4) == MAV_RESULT_DENIED
    # param1 bit 0 only: MAVSDK's 1|128 works like pymavlink's 29.
    assert c.set_mode_px4(4, 3, param1=129) == MAV_RESULT_ACCEPTED
    assert c.custom_mode(c.heartbeat()) == (4, 3)
    assert not sim.commander.armed


def test_binding_a_busy_port_fails_cleanly() -> None:
    ports = MavlinkPorts.for_instance(63)
    blocker = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    blocker.bind((ports.host, ports.gcs_local))
    try:
        with pytest.raises(OSError, match=str(ports.gcs_local)):
            make_sim(63)
    finally:
        blocker.close()
    sim = make_sim(63)  # and the api port was released again
    sim.close()


def _takeoff(c: MavClient) -> None:
    m = c.m
    assert c.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0) == MAV_RESULT_ACCEPTED
    assert c.command(m.MAV_CMD_NAV_TAKEOFF) == MAV_RESULT_ACCEPTED
    c.wait("HEARTBEAT", lambda h: c.custom_mode(h) == (4, 3), timeout_s=6.0)


@pytest.mark.parametrize("px4", [64], indirect=True)
def test_offboard_loss_failsafe_and_setpoint_rules(px4: tuple[Simulator, MavClient]) -> None:
    sim, c = px4
    _takeoff(c)
    stats = sim.endpoint.stats
    # PX4 rejects BODY_OFFSET_NED (9), a partial velocity mask and the force bit; none counts as a stream.
    n0 = stats["setpoints_rejected"]
    c.send(c.velocity_body(1.0, 0.0, 0.0, 0.0, frame=9))
    c.send(c.velocity_body(1.0, 0.0, 0.0, 0.0, type_mask=0x05C7 | 0x10))  # vy ignored, vx/vz used
    c.send(c.velocity_body(1.0, 0.0, 0.0, 0.0, type_mask=0x05C7 | 0x200))
    c.said("frame 9 unsupported")
    c.said("partial velocity mask 0x5d7")
    c.said("force not supported")
    assert stats["setpoints_rejected"] == n0 + 3
    assert c.set_mode_px4(6) == MAV_RESULT_ACCEPTED  # and stays put: no valid stream
    assert c.custom_mode(c.fresh("HEARTBEAT")) == (4, 3)
    # A valid stream (NED velocity + yaw, frame 1, type_mask 0x9C7): OFFBOARD.
    ned = c.mod.set_position_target_local_ned_encode(
        0, 1, 1, 1, 0x9C7, 0, 0, 0, 0.0, 0.0, 0.0, 0, 0, 0, 0.0, 0
    )
    c.start_stream(lambda: ned, 20.0)
    time.sleep(0.3)
    assert c.set_mode_px4(6) == MAV_RESULT_ACCEPTED
    assert c.custom_mode(c.heartbeat()) == (6, 0)
    # Stop the stream: within COM_OF_LOSS_T + 0.5 s of sim time the mode leaves OFFBOARD, to
    # Return (COM_OBL_RC_ACT 0 needs RC; with none PX4 falls back to Return).
    c.stop_stream()
    hb = c.wait("HEARTBEAT", lambda h: c.custom_mode(h) != (6, 0), timeout_s=3.0)
    assert c.custom_mode(hb) == (4, 5)
    change = sim.commander.mode_log[-1]
    assert change.reason == "failsafe: offboard loss"
    t_last = sim.commander.last_setpoint_t_s
    print(f"failsafe {change.t_s - t_last:.3f} s (sim) after the last setpoint")
    assert 1.0 <= change.t_s - t_last <= 1.0 + 0.5, (
        f"failsafe {change.t_s - t_last:.2f} s after the last setpoint"
    )
    assert "Failsafe" in c.said("no offboard signal for 1 s")
    c.said("Failsafe activated")
    assert hb.system_status == 5  # MAV_STATE_CRITICAL while the failsafe holds
    # Body rates through SET_ATTITUDE_TARGET (type_mask 128) also count as a stream.
    rates = c.mod.set_attitude_target_encode(0, 1, 1, 128, [1, 0, 0, 0], 0.0, 0.0, 0.3, 0.4)
    c.start_stream(lambda: rates, 20.0)
    time.sleep(0.3)
    assert c.set_mode_px4(6) == MAV_RESULT_ACCEPTED
    c.wait("ATTITUDE", lambda a: abs(a.yawspeed - 0.3) < 0.05, timeout_s=2.0)
    c.stop_stream()


@pytest.mark.parametrize("px4", [65], indirect=True)
def test_reposition_then_rtl_lands_at_home(px4: tuple[Simulator, MavClient]) -> None:
    sim, c = px4
    m = c.m
    c.send(c.mod.param_set_encode(1, 1, b"RTL_RETURN_ALT", 4.0, 9))
    c.recv("PARAM_VALUE", cond=lambda p: p.param_id == "RTL_RETURN_ALT")
    _takeoff(c)
    # DO_REPOSITION as MAVSDK's goto_location sends it: COMMAND_INT, lat/lon * 1e7, AMSL.
    lat, lon, alt = sim.endpoint.geo.to_global(np.array([6.0, -3.0, -3.0]))
    res = c.command(m.MAV_CMD_DO_REPOSITION, -1, 1, 0, NAN, lat * 1e7, lon * 1e7, alt, use_int=True)
    assert res == MAV_RESULT_ACCEPTED
    c.wait(
        "LOCAL_POSITION_NED",
        lambda p: math.dist((p.x, p.y, p.z), (6.0, -3.0, -3.0)) < 0.2,
        timeout_s=8.0,
    )
    assert c.command(m.MAV_CMD_NAV_RETURN_TO_LAUNCH) == MAV_RESULT_ACCEPTED
    assert c.custom_mode(c.heartbeat()) == (4, 5)
    c.wait("LOCAL_POSITION_NED", lambda p: p.z < -3.9, timeout_s=5.0)  # climbs to RTL_RETURN_ALT
    c.wait("EXTENDED_SYS_STATE", lambda e: e.landed_state == 1, timeout_s=15.0)
    p = c.position()
    assert math.hypot(p.x, p.y) < 0.3
    c.wait("HEARTBEAT", lambda h: not h.base_mode & 128, timeout_s=4.0)
