"""The Autopilot contract: every backend flies the same mission against the SITL shim.

Real UDP, real shim (``sitl.sim.Simulator``, PX4 or ArduPilot flavour, no camera, no
Zenoh) at 4x real time, one instance (so one port set) per case from 100-129:

connect -> wait_ready -> (arm in LAND: CommandDenied) -> arm -> takeoff to 3 m -> start_offboard -> yaw 0.5 rad/s for
2 s -> 1 m/s forward for 2 s -> stop_offboard (hold) -> land (landed, disarmed) -> close.

Legs last 2 s of *autopilot* time (``Telemetry.stamp_s``) and stream at 20 Hz of it, so
the distances do not depend on the speed factor. Plus the typed errors: nothing answers ->
ConnectionTimeout within the timeout; a peer that only sends HEARTBEATs (a real UDP peer,
not a stand-in for our code) -> NotReady, CommandTimeout, then ConnectionLost when it
falls silent.
"""

from __future__ import annotations

import asyncio
import math
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest

from i2s_flight.autopilot import (
    Autopilot,
    CommandDenied,
    CommandTimeout,
    ConnectionLost,
    ConnectionTimeout,
    NotConnected,
    NotReady,
    Telemetry,
    open_autopilot,
)
from i2s_flight.autopilot.base import LANDED_ON_GROUND, wait_for_state
from i2s_flight.types import BodyVelocityCommand

SPEED = 4.0
RATE_HZ = 20.0  # setpoints per second of autopilot time
TAKEOFF_ALT_M = 3.0  # not the autopilots' 2.5 m default: proves alt_m is used
LEG_S = 2.0
FORWARD_M_S = 1.0
YAW_RATE_RAD_S = 0.5


@dataclass(frozen=True)
class Case:
    backend: str
    autopilot: str  # the shim's flavour
    instance: int
    offboard_mode: str
    hold_mode: str
    kwargs: dict[str, Any] = field(default_factory=dict)

    @property
    def id(self) -> str:
        return f"{self.backend}-{self.autopilot}"


CASES = [
    Case("mavlink", "px4", 100, "OFFBOARD", "HOLD"),
    Case("mavlink", "ardupilot", 101, "GUIDED", "LOITER"),
    Case("mavsdk", "px4", 102, "OFFBOARD", "HOLD"),
    # MAVSDK on ArduCopter (issue 16 #7): it asks for the streams itself, and reports
    # ArduCopter's own mode names (its Hold would be BRAKE, which does not arm).
    Case("mavsdk", "ardupilot", 108, "GUIDED", "LOITER"),
]


@pytest.fixture(params=CASES, ids=[c.id for c in CASES])
def flight(request: pytest.FixtureRequest) -> Iterator[tuple[Case, Any]]:
    """A fresh shim of the case's flavour on the case's own ports."""
    sim_mod = pytest.importorskip("sitl.sim", reason="the SITL shim (pybullet) is not importable")
    case: Case = request.param
    cfg = sim_mod.SimConfig(
        world="plain",
        seed=0,
        autopilot=case.autopilot,
        instance=case.instance,
        speed=SPEED,
        camera=None,
        zenoh_endpoint=None,
        # The contract compares the backend's telemetry with the vehicle itself, so the
        # autopilot's estimate is exact here; the strict estimator's drift is flown by
        # tests/app/test_arrival.py and test_back_to_back.py, its reports by
        # tests/sitl/test_estimator.py.
        estimator=sim_mod.EstimatorNoise.none(),
    )
    with sim_mod.Simulator(cfg) as s:
        yield case, s
    assert s.error is None, f"simulator loop died: {s.error!r}"


async def stream(ap: Autopilot, cmd: BodyVelocityCommand, duration_s: float) -> Telemetry:
    """Send ``cmd`` at RATE_HZ of autopilot time until ``duration_s`` of it has passed."""
    start = ap.telemetry().stamp_s
    wall_deadline = time.monotonic() + 3.0 * duration_s / SPEED + 2.0
    while ap.telemetry().stamp_s - start < duration_s:
        assert time.monotonic() < wall_deadline, "autopilot time stopped advancing"
        await ap.send_velocity_body(cmd)
        await asyncio.sleep(1.0 / (RATE_HZ * SPEED))
    return ap.telemetry()


async def settle(ap: Autopilot, max_s: float = 4.0) -> Telemetry:
    """Stream zero velocity until the vehicle has stopped (the braking is part of the leg)."""
    start = ap.telemetry().stamp_s
    hold = BodyVelocityCommand.hold()
    while ap.telemetry().stamp_s - start < max_s:
        if np.linalg.norm(ap.telemetry().v_ned_m_s) < 0.05:
            break
        await ap.send_velocity_body(hold)
        await asyncio.sleep(1.0 / (RATE_HZ * SPEED))
    return ap.telemetry()


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


async def test_contract_flight(flight: tuple[Case, Any]) -> None:
    case, sim = flight
    ap = open_autopilot(case.backend, sim.ports.api_url, **case.kwargs)
    assert isinstance(ap, Autopilot)
    with pytest.raises(NotConnected):
        await ap.arm()
    try:
        # 1. connect: the first HEARTBEAT; 2. ready: position, home, health.
        await ap.connect(timeout_s=5.0)
        if case.backend == "mavlink":
            assert ap.dialect.name == case.autopilot  # type: ignore[attr-defined]
        await ap.wait_ready(timeout_s=10.0)
        t = ap.telemetry()
        assert t.heartbeat_age_s < 1.5
        assert not t.armed and not t.in_air and t.landed_state == LANDED_ON_GROUND
        assert np.all(np.abs(t.p_ned_m) < 0.1), t.p_ned_m  # at home
        assert np.isclose(np.linalg.norm(t.q_ned_frd), 1.0, atol=1e-3)
        assert abs(t.stamp_s - sim.t_s) < 0.5, (t.stamp_s, sim.t_s)  # autopilot (sim) time

        # 3. PX4 and ArduCopter refuse to arm in LAND, where every mission ends: arming
        #    leaves it first, as a ground station does (issue 16 #6).
        await ap.land(wait=False)
        await wait_for_state(ap.telemetry, lambda t: t.mode == "LAND", what="LAND", timeout_s=3.0)
        await ap.arm()
        assert ap.telemetry().armed and ap.telemetry().mode != "LAND", ap.telemetry().summary()
        await ap.disarm()
        await ap.hold()
        assert ap.telemetry().mode == case.hold_mode

        # 4. arm, 5. take off to TAKEOFF_ALT_M.
        await ap.arm()
        assert ap.telemetry().armed
        await ap.takeoff(TAKEOFF_ALT_M)
        t = ap.telemetry()
        assert abs(t.height_m - TAKEOFF_ALT_M) <= 0.2 and t.in_air, t.summary()
        assert abs(sim.vehicle.state.p_ned_m[2] + TAKEOFF_ALT_M) < 0.25

        # 6. offboard, proof of life first.
        await ap.start_offboard(BodyVelocityCommand.hold(), timeout_s=5.0)
        t0 = ap.telemetry()
        assert t0.mode == case.offboard_mode and t0.offboard, t0.summary()

        # 7. yaw rate turns the heading (rad/s on our side, whatever the backend's unit).
        t1 = await stream(ap, BodyVelocityCommand(np.zeros(3), YAW_RATE_RAD_S), LEG_S)
        t1 = await settle(ap)
        turned = wrap(t1.yaw_rad - t0.yaw_rad)
        assert turned == pytest.approx(YAW_RATE_RAD_S * LEG_S, abs=0.2), turned
        assert np.linalg.norm(t1.p_ned_m[:2] - t0.p_ned_m[:2]) < 0.3

        # 8. forward in the body frame = along the (new) heading, altitude kept.
        forward = BodyVelocityCommand(np.array([FORWARD_M_S, 0.0, 0.0]), 0.0)
        await stream(ap, forward, LEG_S)
        t2 = await settle(ap)
        d = t2.p_ned_m - t1.p_ned_m
        heading = np.array([math.cos(t1.yaw_rad), math.sin(t1.yaw_rad)])
        along = float(d[:2] @ heading)
        across = float(d[0] * -heading[1] + d[1] * heading[0])
        assert along == pytest.approx(FORWARD_M_S * LEG_S, abs=0.3), d
        assert abs(across) < 0.3 and abs(d[2]) < 0.3, d
        assert abs(wrap(t2.yaw_rad - t1.yaw_rad)) < 0.1  # yaw_rate 0 holds the heading
        p_true = sim.vehicle.state.p_ned_m
        assert np.linalg.norm(p_true[:2] - t2.p_ned_m[:2]) < 0.2  # telemetry is the vehicle's

        # 9. stop offboard -> hold, in place.
        await ap.stop_offboard()
        t3 = ap.telemetry()
        assert t3.mode == case.hold_mode and not t3.offboard and t3.in_air, t3.summary()
        await asyncio.sleep(1.0 / SPEED)
        assert np.linalg.norm(ap.telemetry().p_ned_m - t3.p_ned_m) < 0.3

        # 10. land: on the ground and disarmed when it returns.
        await ap.land(timeout_s=30.0)
        t4 = ap.telemetry()
        assert not t4.armed and t4.landed_state == LANDED_ON_GROUND and not t4.in_air
        assert abs(t4.height_m) < 0.2 and sim.vehicle.state.on_ground
    finally:
        await ap.close()
    await ap.close()  # idempotent
    with pytest.raises(NotConnected):
        await ap.send_velocity_body(BodyVelocityCommand.hold())


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
async def test_a_refusal_is_typed_and_names_the_autopilots_reason(case: Case) -> None:
    """A vehicle whose pre-arm checks never pass (the strict shim's pre-arm phase made
    endless): arming ends in CommandDenied with the refusal, after asking again."""
    sim_mod = pytest.importorskip("sitl.sim", reason="the SITL shim (pybullet) is not importable")
    cfg = sim_mod.SimConfig(
        world="plain",
        autopilot=case.autopilot,
        instance=case.instance,
        speed=SPEED,
        camera=None,
        zenoh_endpoint=None,
        prearm_s=1e9,
    )
    with sim_mod.Simulator(cfg) as sim:
        ap = open_autopilot(case.backend, sim.ports.api_url, **case.kwargs)
        try:
            await ap.connect(timeout_s=5.0)
            with pytest.raises(CommandDenied) as denied:
                await ap.arm(timeout_s=2.0)
        finally:
            await ap.close()
    assert any(w in denied.value.result for w in ("DENIED", "FAILED", "REJECTED")), denied.value
    assert not sim.commander.armed


async def test_position_age_counts_from_the_last_position_not_the_heartbeat(
    flight: tuple[Case, Any],
) -> None:
    """The shim stops LOCAL_POSITION_NED (its test switch) and keeps its HEARTBEATs: the
    position's age grows while the heartbeat's does not, and falls once positions return."""
    case, sim = flight
    ap = open_autopilot(case.backend, sim.ports.api_url, **case.kwargs)
    try:
        await ap.connect(timeout_s=5.0)
        await ap.wait_ready(timeout_s=10.0)
        t = ap.telemetry()
        assert t.position_age_s < 0.5, t.position_age_s
        assert abs(t.position_stamp_s - sim.t_s) < 0.5, (t.position_stamp_s, sim.t_s)
        sim.endpoint.freeze_local_position = True
        try:
            await asyncio.sleep(1.0)
            t = ap.telemetry()
        finally:
            sim.endpoint.freeze_local_position = False
        assert t.position_age_s > 0.8, t.position_age_s
        assert t.heartbeat_age_s < 1.5, t.heartbeat_age_s  # the link never looked lost
        assert sim.t_s - t.position_stamp_s > 0.8 * SPEED  # its stamp stood still too
        deadline = time.monotonic() + 2.0
        while ap.telemetry().position_age_s > 0.2:
            assert time.monotonic() < deadline, "positions did not come back"
            await asyncio.sleep(0.02)
    finally:
        await ap.close()


@pytest.mark.parametrize(
    ("backend", "url"),
    [
        ("mavlink", "udpin://127.0.0.1:14665"),
        ("mavlink", "udpout://127.0.0.1:14666"),
        ("mavsdk", "udpin://127.0.0.1:14667"),
    ],
)
async def test_nothing_answers_connection_timeout(backend: str, url: str) -> None:
    ap = open_autopilot(backend, url)
    t0 = time.monotonic()
    with pytest.raises(ConnectionTimeout, match="no autopilot HEARTBEAT") as info:
        await ap.connect(timeout_s=1.0)
    elapsed = time.monotonic() - t0
    assert 0.9 <= elapsed < 2.0, elapsed
    assert info.value.timeout_s == 1.0
    await ap.close()  # safe after a failed connect


class HeartbeatOnlyPeer:
    """A UDP peer that claims to be a PX4 autopilot in HOLD and never answers anything."""

    def __init__(self, port: int) -> None:
        from pymavlink import mavutil
        from pymavlink.dialects.v20 import common

        self._conn = mavutil.mavlink_connection(f"udpout:127.0.0.1:{port}")
        self._conn.mav = common.MAVLink(self._conn, srcSystem=1, srcComponent=1)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        while not self._stop.wait(0.2):
            self._conn.mav.heartbeat_send(2, 12, 1, 0x03040000, 3)  # quad, PX4, AUTO.LOITER

    def __enter__(self) -> HeartbeatOnlyPeer:
        self._thread.start()
        return self

    def silence(self) -> None:
        self._stop.set()
        self._thread.join()

    def __exit__(self, *exc: object) -> None:
        self.silence()
        self._conn.close()


@pytest.mark.parametrize(("backend", "port"), [("mavlink", 14668), ("mavsdk", 14669)])
async def test_typed_errors_from_a_silent_autopilot(backend: str, port: int) -> None:
    ap = open_autopilot(backend, f"udpin://0.0.0.0:{port}")
    try:
        with HeartbeatOnlyPeer(port) as peer:
            await ap.connect(timeout_s=5.0)
            assert ap.telemetry().heartbeat_age_s < 1.0
            assert ap.telemetry().mode in ("HOLD", "UNKNOWN")  # MAVSDK reports on the next one

            with pytest.raises(NotReady) as not_ready:
                await ap.wait_ready(timeout_s=0.5)
            assert any("HOME_POSITION" in r for r in not_ready.value.reasons)

            t0 = time.monotonic()
            with pytest.raises(CommandTimeout):
                await ap.arm(timeout_s=5.0)
            assert time.monotonic() - t0 < 5.5

            peer.silence()
            t0 = time.monotonic()
            with pytest.raises(ConnectionLost):
                await ap.wait_ready(timeout_s=10.0)
            assert time.monotonic() - t0 < 4.0  # the 3 s link timeout, not the 10 s wait
    finally:
        await ap.close()
