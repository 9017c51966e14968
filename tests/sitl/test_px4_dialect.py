"""The PX4 dialect as the real PX4 v1.18 behaved (issue 16): the OFFBOARD answer without
setpoints, the offboard-loss failsafe with no RC, HEARTBEAT base_mode and system_status,
message-interval rounding, the stream set and rates per port, and the mode after a
landing. The real shim over real UDP (pymavlink as the ground station).

MAVLink instances 120-127 belong to this file.
"""

from __future__ import annotations

import time
from collections import Counter

import pytest

from tests.sitl._mav_client import PX4_LOITER, PX4_OFFBOARD, MavClient, make_sim

ACCEPTED = 0
PX4_RTL, PX4_LAND = (4, 5), (4, 6)
CUSTOM, STABILIZE, GUIDED, AUTO, ARMED = 0x01, 0x10, 0x08, 0x04, 0x80
MAV_STATE_UNINIT, MAV_STATE_STANDBY, MAV_STATE_ACTIVE, MAV_STATE_CRITICAL = 0, 3, 4, 5


def _arm_and_take_off(c: MavClient, alt_m: float = 2.0) -> None:
    assert c.command(c.m.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == ACCEPTED
    assert c.command(c.m.MAV_CMD_NAV_TAKEOFF, *[float("nan")] * 6, 488.0 + alt_m) == ACCEPTED
    c.wait("HEARTBEAT", lambda h: c.custom_mode(h) == PX4_LOITER and h.base_mode & ARMED, 20.0)
    c.wait("LOCAL_POSITION_NED", lambda p: p.z < -(alt_m - 0.2), 20.0)


def _enter_offboard(c: MavClient) -> None:
    c.start_stream(lambda: c.velocity_body(0.0, 0.0, 0.0, 0.0))
    time.sleep(0.3)
    assert c.set_mode_px4(*PX4_OFFBOARD) == ACCEPTED
    c.wait("HEARTBEAT", lambda h: c.custom_mode(h) == PX4_OFFBOARD, 3.0)


def test_offboard_without_setpoints_is_accepted_and_changes_nothing() -> None:
    """Real PX4: ACCEPTED, it stays in its mode (on the ground and in the air) and says
    "Switching to Offboard is currently not available"; only the HEARTBEAT tells."""
    with make_sim(120, speed=2.0) as sim, MavClient(sim.ports.api_remote) as c:
        sim.start()
        c.heartbeat()
        for where in ("ground", "air"):
            if where == "air":
                _arm_and_take_off(c)
            c.texts.clear()
            assert c.set_mode_px4(*PX4_OFFBOARD) == ACCEPTED
            assert c.said("Switching to Offboard is currently not available")
            for _ in range(2):  # the next HEARTBEATs: still in Hold
                assert c.custom_mode(c.fresh("HEARTBEAT", 3.0)) == PX4_LOITER, where
        sim.stop()


@pytest.mark.parametrize(("action", "then"), [(None, PX4_RTL), (1, PX4_RTL), (5, PX4_LOITER)])
def test_offboard_loss_with_no_rc_says_failsafe_activated_then_returns(
    action: int | None, then: tuple[int, int]
) -> None:
    """Real PX4 (COM_OBL_RC_ACT 0, no RC): "Failsafe activated" 1.04 s after the setpoints
    stopped, then AUTO.RTL. Position/Altitude (0, 1) need RC and fall back to Return; Hold
    (5) is obeyed."""
    instance = {None: 121, 1: 122, 5: 123}[action]
    with make_sim(instance, speed=2.0) as sim, MavClient(sim.ports.api_remote) as c:
        if action is not None:
            sim.params.set("COM_OBL_RC_ACT", action)
        sim.params.set("RTL_RETURN_ALT", 3.0)
        sim.start()
        c.heartbeat()
        _arm_and_take_off(c)
        _enter_offboard(c)
        c.stop_stream()
        t_last_ms = c.position().time_boot_ms  # the stream has stopped by now (sim time)
        c.texts.clear()
        assert c.said("Failsafe activated", timeout_s=5.0)
        hb = c.wait("HEARTBEAT", lambda h: c.custom_mode(h) != PX4_OFFBOARD, 5.0)
        t_fs_ms = c.position().time_boot_ms
        assert c.custom_mode(hb) == then
        assert hb.system_status == MAV_STATE_CRITICAL  # PX4: armed with a failsafe active
        sim.stop()
    loss_s = [m.t_s for m in sim.commander.mode_log if m.reason.startswith("failsafe")]
    assert len(loss_s) == 1
    # COM_OF_LOSS_T is 1 s of sim time after the last setpoint, which came before t_last.
    assert t_last_ms / 1000 - 0.2 <= loss_s[0] <= t_fs_ms / 1000 + 0.1
    assert loss_s[0] - (sim.commander.last_setpoint_t_s) == pytest.approx(1.0, abs=0.02)


def test_heartbeat_base_mode_and_system_status_as_px4_sends_them() -> None:
    """PX4 HEARTBEAT.hpp: CUSTOM_MODE | ARMED | STABILIZE (attitude controlled) | AUTO and
    GUIDED in auto modes; system_status UNINIT until it could arm, then STANDBY/ACTIVE."""
    sim = make_sim(124, ideal=False, prearm_s=8.0, speed=2.0)
    with sim, MavClient(sim.ports.api_remote) as c:
        sim.start()
        boot = c.heartbeat()
        assert boot.system_status == MAV_STATE_UNINIT  # cold boot, pre-arm checks failing
        assert boot.base_mode == CUSTOM | AUTO | GUIDED | STABILIZE  # 0x1D, disarmed Hold
        c.wait("HEARTBEAT", lambda h: h.system_status == MAV_STATE_STANDBY, 10.0)
        _arm_and_take_off(c)
        hb = c.fresh("HEARTBEAT", 3.0)
        assert (hb.base_mode, hb.system_status) == (0x9D, MAV_STATE_ACTIVE)
        _enter_offboard(c)
        hb = c.fresh("HEARTBEAT", 3.0)
        assert hb.base_mode == 0x91  # the real v1.18, armed in OFFBOARD
        assert hb.base_mode & ARMED  # what the app reads "armed" from
        assert c.custom_mode(hb) == PX4_OFFBOARD  # and the mode from custom_mode
        c.stop_stream()
        sim.stop()


def test_a_100000_us_interval_is_exactly_10_hz() -> None:
    """SET_MESSAGE_INTERVAL 100000 us reads back as 100000 (it read 99999) and streams at
    10 Hz of sim time."""
    with make_sim(125, speed=2.0) as sim, MavClient(sim.ports.api_remote) as c:
        sim.start()
        c.heartbeat()
        msg_id = c.m.MAVLINK_MSG_ID_VFR_HUD
        assert c.command(c.m.MAV_CMD_SET_MESSAGE_INTERVAL, msg_id, 100000.0) == ACCEPTED
        c.send(
            c.mod.command_long_encode(1, 1, c.m.MAV_CMD_GET_MESSAGE_INTERVAL, 0, msg_id, *[0] * 6)
        )
        got = c.wait("MESSAGE_INTERVAL", lambda m: m.message_id == msg_id, 3.0)
        assert got.interval_us == 100000
        c.drain()
        stamps = _boot_ms_of(c, "VFR_HUD", 40, also="ATTITUDE")
        sim.stop()
    span_s = (stamps[-1] - stamps[0]) / 1000.0
    assert (len(stamps) - 1) / span_s == pytest.approx(10.0, rel=0.03)


def _boot_ms_of(c: MavClient, name: str, n: int, also: str) -> list[int]:
    """The sim time (ms) at which each of ``n`` messages ``name`` came: from the latest
    ``also`` (which carries time_boot_ms) seen before it."""
    stamps: list[int] = []
    last_ms = None
    while len(stamps) < n:
        m = c.recv([name, also], 5.0)
        if m.get_type() == also:
            last_ms = m.time_boot_ms
        elif last_ms is not None:
            stamps.append(last_ms)
    return stamps


def _types_and_rates(c: MavClient, sim_s: float) -> tuple[Counter[str], float]:
    """Message counts over ``sim_s`` of sim time (clocked by ATTITUDE's time_boot_ms)."""
    c.drain()
    counts: Counter[str] = Counter()
    t0 = t1 = None
    while t0 is None or t1 is None or t1 - t0 < sim_s * 1000:
        m = c.recv(None, 5.0)
        if m.get_srcSystem() != 1:
            continue
        counts[m.get_type()] += 1
        if m.get_type() == "ATTITUDE":
            t0 = m.time_boot_ms if t0 is None else t0
            t1 = m.time_boot_ms
    assert t0 is not None and t1 is not None
    return counts, (t1 - t0) / 1000.0


ONBOARD_TYPES = {
    "HEARTBEAT", "TIMESYNC", "HIGHRES_IMU", "LOCAL_POSITION_NED", "ATTITUDE", "ALTITUDE",
    "ODOMETRY", "ATTITUDE_QUATERNION", "EXTENDED_SYS_STATE", "GLOBAL_POSITION_INT",
    "GPS_GLOBAL_ORIGIN", "GPS_RAW_INT", "PING", "POSITION_TARGET_LOCAL_NED",
    "SCALED_PRESSURE", "SYS_STATUS", "SYSTEM_TIME", "VFR_HUD",
}  # fmt: skip
GCS_TYPES = {
    "HEARTBEAT", "ALTITUDE", "ATTITUDE", "ATTITUDE_QUATERNION", "EXTENDED_SYS_STATE",
    "GLOBAL_POSITION_INT", "GPS_GLOBAL_ORIGIN", "GPS_RAW_INT", "LOCAL_POSITION_NED",
    "POSITION_TARGET_LOCAL_NED", "SCALED_PRESSURE", "SYS_STATUS", "VFR_HUD",
}  # fmt: skip


def test_each_port_streams_px4s_set_at_px4s_rates() -> None:
    """The strict shim (ideal keeps its light set). 14540 (onboard): ATTITUDE 100 Hz,
    ATTITUDE_QUATERNION and GLOBAL_POSITION_INT 50 Hz, LOCAL_POSITION_NED 30 Hz; 14550 (normal + px4-rc.mavlink): LOCAL_POSITION_NED and
    ATTITUDE 50 Hz (the shim had 5 and 15), no HIGHRES_IMU, ODOMETRY or TIMESYNC."""
    sim = make_sim(126, ideal=False, prearm_s=0.5, speed=2.0)
    with sim, MavClient(sim.ports.api_remote) as api, MavClient(sim.ports.gcs_remote) as gcs:
        sim.start()
        api.heartbeat()
        gcs.heartbeat()
        api.wait("HEARTBEAT", lambda h: h.system_status == MAV_STATE_STANDBY, 5.0)
        assert api.command(api.m.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == ACCEPTED
        assert api.command(api.m.MAV_CMD_NAV_TAKEOFF, *[float("nan")] * 7) == ACCEPTED
        time.sleep(1.0)  # climbing: the position controller has a target
        onboard, span_api = _types_and_rates(api, 3.0)
        normal, span_gcs = _types_and_rates(gcs, 3.0)
        sim.stop()
    assert set(onboard) >= ONBOARD_TYPES, ONBOARD_TYPES - set(onboard)
    assert set(normal) >= GCS_TYPES, GCS_TYPES - set(normal)
    assert not {"HIGHRES_IMU", "ODOMETRY", "TIMESYNC", "SYSTEM_TIME"} & set(normal)

    def hz(counts: Counter[str], name: str, span_s: float) -> float:
        return counts[name] / span_s

    assert hz(onboard, "ATTITUDE", span_api) == pytest.approx(100.0, rel=0.05)
    assert hz(onboard, "ATTITUDE_QUATERNION", span_api) == pytest.approx(50.0, rel=0.05)
    assert hz(onboard, "LOCAL_POSITION_NED", span_api) == pytest.approx(30.0, rel=0.08)
    assert hz(onboard, "HIGHRES_IMU", span_api) == pytest.approx(50.0, rel=0.05)
    assert hz(normal, "LOCAL_POSITION_NED", span_gcs) == pytest.approx(50.0, rel=0.05)
    assert hz(normal, "ATTITUDE", span_gcs) == pytest.approx(50.0, rel=0.05)


def test_after_landing_px4_returns_to_the_users_mode_not_loiter() -> None:
    """A LAND ordered from OFFBOARD: landed and disarmed, PX4 shows OFFBOARD again (its
    UserModeIntention), where the shim used to go to AUTO.LOITER."""
    with make_sim(127, speed=3.0) as sim, MavClient(sim.ports.api_remote) as c:
        sim.start()
        c.heartbeat()
        _arm_and_take_off(c, alt_m=1.5)
        _enter_offboard(c)
        assert c.command(c.m.MAV_CMD_NAV_LAND) == ACCEPTED
        c.wait("HEARTBEAT", lambda h: c.custom_mode(h) == PX4_LAND, 3.0)
        c.stop_stream()
        hb = c.wait("HEARTBEAT", lambda h: not h.base_mode & ARMED, 30.0)
        hb = c.fresh("HEARTBEAT", 3.0)
        assert c.custom_mode(hb) == PX4_OFFBOARD and not hb.base_mode & ARMED
        # It cannot arm there without setpoints: UNINIT, and a refusal until it leaves.
        assert hb.system_status == MAV_STATE_UNINIT
        assert c.command(c.m.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) != ACCEPTED
        assert c.set_mode_px4(*PX4_LOITER) == ACCEPTED
        assert c.command(c.m.MAV_CMD_COMPONENT_ARM_DISARM, 1.0) == ACCEPTED
        sim.stop()
    reasons = [(m.mode.name, m.reason) for m in sim.commander.mode_log]
    assert ("OFFBOARD", "disarmed") in reasons, reasons
