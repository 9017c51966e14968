"""The ArduCopter dialect through pymavlink (ardupilotmega) over loopback UDP (instances 69, 80,
84-86)."""

from __future__ import annotations

import math
import time
from collections.abc import Iterator

import numpy as np
import pytest

from sitl.commander import NavMode
from sitl.sim import Simulator
from tests.sitl._mav_client import MavClient, make_sim, running

ACCEPTED, FAILED = 0, 4
GUIDED, LOITER, RTL, LAND, STABILIZE, BRAKE = 4, 5, 6, 9, 0, 17


@pytest.fixture
def ardu(request: pytest.FixtureRequest) -> Iterator[tuple[Simulator, MavClient]]:
    sim = make_sim(request.param, autopilot="ardupilot")
    with running(sim, dialect="ardupilotmega") as client:
        yield sim, client


def _mode(c: MavClient, number: int) -> int:
    # ArduPilot style: unused params 0, param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED.
    return c.command(c.m.MAV_CMD_DO_SET_MODE, 1, number, 0, 0, 0, 0, 0)


@pytest.mark.parametrize("ardu", [69], indirect=True)
def test_ardupilot_guided_takeoff_body_offset_velocity_timeout_land(
    ardu: tuple[Simulator, MavClient],
) -> None:
    sim, c = ardu
    m = c.m
    hb = c.heartbeat()
    assert (hb.type, hb.autopilot, hb.custom_mode) == (2, 3, STABILIZE)
    # 1. Takeoff outside GUIDED, or disarmed, fails as on ArduCopter.
    assert c.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == FAILED
    assert _mode(c, GUIDED) == ACCEPTED
    assert c.heartbeat().custom_mode == GUIDED
    assert c.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == FAILED
    # 2. GUIDED, armed, takeoff to param7 = 3 m above home; the mode stays GUIDED.
    assert c.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, 0, 0, 0, 0, 0) == ACCEPTED
    assert c.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 3.0) == ACCEPTED
    c.wait("EXTENDED_SYS_STATE", lambda e: e.landed_state == 2, timeout_s=8.0)
    c.wait("LOCAL_POSITION_NED", lambda p: p.z < -2.95, timeout_s=8.0)
    time.sleep(0.5)
    p0 = c.position()
    assert abs(-p0.z - 3.0) < 0.2
    assert c.heartbeat().custom_mode == GUIDED
    # 3. BODY_OFFSET_NED (9) velocity with yaw_rate 0 (type_mask 0x05C7): 3 m along the heading.
    yaw0 = float(c.fresh("ATTITUDE").yaw)
    stop = c.velocity_body(0.0, 0.0, 0.0, 0.0, frame=9)
    c.run_for_sim_s(c.velocity_body(1.0, 0.0, 0.0, 0.0, frame=9), 3.0, then=stop)
    time.sleep(1.5)
    p1 = c.position()
    d = np.array([p1.x - p0.x, p1.y - p0.y])
    along = float(d @ [math.cos(yaw0), math.sin(yaw0)])
    across = float(d @ [-math.sin(yaw0), math.cos(yaw0)])
    print(
        f"ardupilot: takeoff alt {-p0.z:.3f} m; frame 9 1 m/s x 3 s -> {along:.3f} m along, {across:.3f} across"
    )
    assert abs(along - 3.0) < 0.3, f"moved {along:.2f} m along the heading"
    assert abs(across) < 0.3 and abs(p1.z - p0.z) < 0.3
    assert sim.endpoint.stats["setpoints_rejected"] == 0
    # 4. GUID_TIMEOUT (3 s): after the stream stops, the last velocity holds 3 s, then it stops.
    right_1 = c.velocity_body(0.0, 1.0, 0.0, 0.0, frame=8)
    c.send(right_1)
    c.start_stream(lambda: right_1, 50.0)
    t0 = c.position().time_boot_ms
    c.wait("LOCAL_POSITION_NED", lambda p: p.time_boot_ms - t0 >= 1000, timeout_s=3.0)
    c.stop_stream()
    time.sleep(2.5)  # ~10 s of sim time
    p2 = c.position()
    time.sleep(0.5)
    p3 = c.position()
    assert math.hypot(p3.x - p2.x, p3.y - p2.y) < 0.05, "still moving after GUID_TIMEOUT"
    right = float(np.array([p2.x - p1.x, p2.y - p1.y]) @ [-math.sin(yaw0), math.cos(yaw0)])
    print(f"ardupilot: 1 s streamed + GUID_TIMEOUT -> {right:.3f} m, then stopped")
    assert 3.5 < right < 4.7, f"moved {right:.2f} m right; expected ~4 (1 s streamed + 3 s timeout)"
    assert sim.commander.mode is NavMode.GUIDED
    # 5. LAND (mode 9): ArduCopter disarms at touchdown.
    assert _mode(c, LAND) == ACCEPTED
    c.wait("EXTENDED_SYS_STATE", lambda e: e.landed_state == 1, timeout_s=10.0)
    c.wait("HEARTBEAT", lambda h: not h.base_mode & 128, timeout_s=3.0)
    assert c.heartbeat().custom_mode == LAND
    assert "Disarmed by landing" in c.said("Disarmed")


@pytest.mark.parametrize("ardu", [80], indirect=True)
def test_ardupilot_params_set_mode_message_and_frames(ardu: tuple[Simulator, MavClient]) -> None:
    sim, c = ardu
    m = c.m
    # C-cast parameter encoding: integers are plain floats.
    c.send(c.mod.param_request_read_encode(1, 1, b"DISARM_DELAY", -1))
    pv = c.recv("PARAM_VALUE", cond=lambda p: p.param_id == "DISARM_DELAY")
    assert pv.param_value == 10.0 and pv.param_type == m.MAV_PARAM_TYPE_INT8
    c.send(c.mod.param_set_encode(1, 1, b"GUID_TIMEOUT", 1.5, m.MAV_PARAM_TYPE_REAL32))
    assert c.recv(
        "PARAM_VALUE", cond=lambda p: p.param_id == "GUID_TIMEOUT"
    ).param_value == pytest.approx(1.5)
    # SET_MODE (11) changes the mode and is not acknowledged (ArduPilot stopped acking it
    # in 2020, ardupilot#14452): the HEARTBEAT shows the mode.
    c.send(c.mod.set_mode_encode(1, 1, GUIDED))
    c.wait("HEARTBEAT", lambda h: h.custom_mode == GUIDED, timeout_s=3.0)
    c.send(c.mod.set_mode_encode(1, 1, LOITER))
    c.wait("HEARTBEAT", lambda h: h.custom_mode == LOITER, timeout_s=3.0)
    assert "COMMAND_ACK" not in c.last, "SET_MODE was acknowledged"
    # Manual modes are accepted on the ground; LAND refuses arming.
    assert _mode(c, STABILIZE) == ACCEPTED
    assert c.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, 0, 0, 0, 0, 0) == ACCEPTED
    assert c.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0) == ACCEPTED
    assert _mode(c, LAND) == ACCEPTED
    assert c.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, 0, 0, 0, 0, 0) == FAILED
    assert _mode(c, 3) == 2  # AUTO (missions) is not simulated: DENIED
    assert sim.commander.mode is NavMode.LAND


@pytest.mark.parametrize("ardu", [84], indirect=True)
def test_brake_stops_and_holds_and_refuses_arming(ardu: tuple[Simulator, MavClient]) -> None:
    sim, c = ardu
    m = c.m
    assert _mode(c, BRAKE) == ACCEPTED and c.heartbeat().custom_mode == BRAKE
    assert c.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, 0, 0, 0, 0, 0) == FAILED
    assert "Arm: BRAKE mode not armable" in c.said("not armable")
    assert _mode(c, GUIDED) == ACCEPTED
    assert c.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, 0, 0, 0, 0, 0) == ACCEPTED
    assert c.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 2.0) == ACCEPTED
    c.wait("LOCAL_POSITION_NED", lambda p: p.z < -1.9, timeout_s=8.0)
    fast = c.velocity_body(2.0, 0.0, 0.0, 0.0, frame=8)
    c.start_stream(lambda: fast, 50.0)
    c.wait("LOCAL_POSITION_NED", lambda p: math.hypot(p.vx, p.vy) > 1.5, timeout_s=5.0)
    c.stop_stream()
    assert _mode(c, BRAKE) == ACCEPTED  # at ~2 m/s: it stops, then holds where it stopped
    c.wait("LOCAL_POSITION_NED", lambda p: math.hypot(p.vx, p.vy) < 0.05, timeout_s=5.0)
    p1 = c.position()
    time.sleep(1.0)  # ~4 s of sim time
    p2 = c.position()
    assert math.hypot(p2.x - p1.x, p2.y - p1.y) < 0.1 and abs(p2.z - p1.z) < 0.1
    assert c.heartbeat().custom_mode == BRAKE and sim.commander.mode is NavMode.BRAKE


@pytest.mark.parametrize("ardu", [85], indirect=True)
def test_base_mode_and_system_status_are_arducopters(ardu: tuple[Simulator, MavClient]) -> None:
    """A real ArduCopter: 81 STABILIZE disarmed, 209 armed, 217 GUIDED armed, 89 LAND
    disarmed (STABILIZE_ENABLED always); STANDBY on the ground, armed too; ACTIVE flying."""
    _, c = ardu
    m = c.m

    def hb_is(mode: int, base: int, status: int) -> None:
        c.wait("HEARTBEAT", lambda h: h.custom_mode == mode and h.base_mode == base, 3.0)
        assert c.heartbeat().system_status == status, c.heartbeat()

    hb_is(STABILIZE, 81, m.MAV_STATE_STANDBY)
    assert c.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, 0, 0, 0, 0, 0) == ACCEPTED
    hb_is(STABILIZE, 209, m.MAV_STATE_STANDBY)
    assert c.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 0, 0, 0, 0, 0) == ACCEPTED
    assert _mode(c, GUIDED) == ACCEPTED  # armed again at once: before the auto-disarm
    assert c.command(m.MAV_CMD_COMPONENT_ARM_DISARM, 1, 0, 0, 0, 0, 0, 0) == ACCEPTED
    hb_is(GUIDED, 217, m.MAV_STATE_STANDBY)  # armed, on the ground
    assert c.command(m.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, 0, 0, 1.5) == ACCEPTED
    c.wait("EXTENDED_SYS_STATE", lambda e: e.landed_state == 2, timeout_s=8.0)
    hb_is(GUIDED, 217, m.MAV_STATE_ACTIVE)
    assert _mode(c, LAND) == ACCEPTED
    c.wait("HEARTBEAT", lambda h: not h.base_mode & 128, timeout_s=15.0)
    hb_is(LAND, 89, m.MAV_STATE_STANDBY)


def test_a_cold_arducopter_boots_then_sets_home_before_it_can_arm() -> None:
    """Strict shim: HEARTBEAT BOOT at first; no HOME_POSITION (a request is ACCEPTED and
    answered with nothing) until home is set, at 20/42 of the pre-arm phase, as on the
    real one (home ~20 s, positions and arming ~42 s)."""
    sim = make_sim(86, autopilot="ardupilot", speed=1.0, ideal=False, prearm_s=8.0)
    home_set_s = sim.commander.realism.home_set_s
    assert home_set_s == pytest.approx(8.0 * 20 / 42)
    with running(sim, dialect="ardupilotmega") as c:
        m = c.m
        assert c.heartbeat().system_status == m.MAV_STATE_BOOT
        assert c.command(m.MAV_CMD_REQUEST_MESSAGE, 242, 0, 0, 0, 0, 0, 0) == ACCEPTED
        with pytest.raises(TimeoutError):
            c.recv("HOME_POSITION", timeout_s=0.5)
        assert sim.t_s < home_set_s
        c.wait("HEARTBEAT", lambda h: h.system_status == m.MAV_STATE_STANDBY, timeout_s=3.0)
        while sim.t_s < home_set_s + 0.1:
            time.sleep(0.05)
        assert c.command(m.MAV_CMD_REQUEST_MESSAGE, 242, 0, 0, 0, 0, 0, 0) == ACCEPTED
        home = c.recv("HOME_POSITION", timeout_s=2.0)
        assert abs(home.x) < 0.01 and abs(home.y) < 0.01
        assert sim.t_s < sim.commander.realism.prearm_s  # before the vehicle may arm
