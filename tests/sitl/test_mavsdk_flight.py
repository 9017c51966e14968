"""A whole flight through the native MAVSDK 4.x API against the shim (instance 67).

MAVSDK discovers the shim as it discovers PX4 SITL (``udpin`` on the API remote port),
checks health, arms, takes off, streams body velocities in offboard and lands. Every
wait is bounded by ``asyncio.wait_for``.
"""

from __future__ import annotations

import asyncio
import math
from collections.abc import AsyncIterator, Callable
from contextlib import aclosing
from typing import Any, TypeVar

import numpy as np
import pytest

from tests.sitl._mav_client import assert_released, make_sim

mavsdk_asyncio = pytest.importorskip("mavsdk.asyncio")
from mavsdk.asyncio import ComponentType, Configuration, Mavsdk  # noqa: E402
from mavsdk.asyncio.plugins.action import ActionAsync  # noqa: E402
from mavsdk.asyncio.plugins.offboard import OffboardAsync, VelocityBodyYawspeed  # noqa: E402
from mavsdk.asyncio.plugins.telemetry import TelemetryAsync  # noqa: E402
from mavsdk.plugins.telemetry import FlightMode  # noqa: E402

T = TypeVar("T")


async def until(stream: AsyncIterator[T], pred: Callable[[T], bool], timeout_s: float) -> T:
    """The first item of a MAVSDK stream for which ``pred`` holds; the stream is closed after."""

    async def first() -> T:
        async with aclosing(stream) as items:  # type: ignore[type-var]
            async for item in items:
                if pred(item):
                    return item
        raise AssertionError("stream ended")

    return await asyncio.wait_for(first(), timeout_s)


async def sim_sleep(sim: Any, dt_s: float, timeout_s: float = 10.0) -> None:
    """Sleep ``dt_s`` of simulation time."""
    end = sim.t_s + dt_s

    async def wait() -> None:
        while sim.t_s < end:  # noqa: ASYNC110 -- sim time advances in the simulator's thread
            await asyncio.sleep(0.005)

    await asyncio.wait_for(wait(), timeout_s)


async def ned(tel: TelemetryAsync) -> np.ndarray:
    pv = await asyncio.wait_for(tel.position_velocity_ned(), 2.0)
    return np.array([pv.position.north_m, pv.position.east_m, pv.position.down_m])


async def test_mavsdk_health_arm_takeoff_offboard_body_velocity_land() -> None:
    sim = make_sim(67)
    sim.start()
    try:
        cfg = Configuration.create_with_component_type(ComponentType.GROUND_STATION)
        async with Mavsdk(cfg) as mav:
            # 1. Discovery: MAVSDK listens; the shim speaks first.
            await asyncio.wait_for(
                mav.add_any_connection(f"udpin://0.0.0.0:{sim.ports.api_remote}"), 5.0
            )
            system = await asyncio.wait_for(mav.first_autopilot(timeout_s=8.0), 10.0)
            assert system is not None, "MAVSDK found no autopilot"
            tel, act, off = TelemetryAsync(system), ActionAsync(system), OffboardAsync(system)
            # 2. Health (gyro, accel, mag, local, global, home) and the takeoff altitude param.
            await until(tel.subscribe_health_all_ok(), bool, 15.0)
            assert await asyncio.wait_for(act.get_takeoff_altitude(), 5.0) == pytest.approx(2.5)
            # 3. Arm, take off: in air, then Hold at MIS_TAKEOFF_ALT.
            await asyncio.wait_for(act.arm(), 5.0)
            await until(tel.subscribe_armed(), bool, 5.0)
            await asyncio.wait_for(act.takeoff(), 5.0)
            await until(tel.subscribe_in_air(), bool, 5.0)
            await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.HOLD, 10.0)
            await sim_sleep(sim, 1.0)
            p0 = await ned(tel)
            takeoff_alt = float(-p0[2])
            assert abs(takeoff_alt - 2.5) < 0.2, f"takeoff altitude {takeoff_alt:.2f} m"
            # 4. Offboard: a setpoint first, then start(); the heartbeat shows OFFBOARD.
            await asyncio.wait_for(
                off.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0)), 2.0
            )
            await asyncio.wait_for(off.start(), 5.0)
            await until(tel.subscribe_flight_mode(), lambda m: m == FlightMode.OFFBOARD, 5.0)
            yaw0 = math.radians((await asyncio.wait_for(tel.attitude_euler(), 2.0)).yaw_deg)
            p0 = await ned(tel)
            # 5. 1 m/s forward for 3 s of sim time, then stop: 3 m along the heading.
            await asyncio.wait_for(
                off.set_velocity_body(VelocityBodyYawspeed(1.0, 0.0, 0.0, 0.0)), 2.0
            )
            await sim_sleep(sim, 3.0)
            await asyncio.wait_for(
                off.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0)), 2.0
            )
            await sim_sleep(sim, 5.0)
            d = (await ned(tel)) - p0
            along = float(d[0] * math.cos(yaw0) + d[1] * math.sin(yaw0))
            across = float(-d[0] * math.sin(yaw0) + d[1] * math.cos(yaw0))
            print(
                f"mavsdk: takeoff alt {takeoff_alt:.3f} m; 1 m/s x 3 s -> {along:.3f} m along, {across:.3f} across"
            )
            assert abs(along - 3.0) < 0.3, f"moved {along:.2f} m along the heading"
            assert abs(across) < 0.3 and abs(d[2]) < 0.3
            # 6. Yaw rate (deg/s in MAVSDK's API, rad/s on the wire): 30 deg/s for 2 s -> ~60 deg.
            await asyncio.wait_for(
                off.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 30.0)), 2.0
            )
            await sim_sleep(sim, 2.0)
            await asyncio.wait_for(
                off.set_velocity_body(VelocityBodyYawspeed(0.0, 0.0, 0.0, 0.0)), 2.0
            )
            await sim_sleep(sim, 1.5)
            yaw1 = math.radians((await asyncio.wait_for(tel.attitude_euler(), 2.0)).yaw_deg)
            turned = math.degrees((yaw1 - yaw0 + math.pi) % (2 * math.pi) - math.pi)
            print(f"mavsdk: 30 deg/s x 2 s -> {turned:.1f} deg")
            assert 50.0 < turned < 70.0, f"turned {turned:.1f} deg, expected ~60"
            # 7. Leave offboard (Hold), land, auto-disarm.
            await asyncio.wait_for(off.stop(), 5.0)
            await asyncio.wait_for(act.land(), 5.0)
            await until(tel.subscribe_in_air(), lambda a: not a, 15.0)
            await until(tel.subscribe_armed(), lambda a: not a, 10.0)
            assert abs((await ned(tel))[2]) < 0.05
    finally:
        sim.stop()
    assert sim.error is None, f"sim loop died: {sim.error!r}"
    assert sim.endpoint.stats["internal_errors"] == 0
    assert_released(sim.ports)  # MAVSDK's udpin socket too
    print(
        "mavsdk sent:",
        {
            k: v
            for k, v in sorted(sim.endpoint.stats.items())
            if k.startswith(("rx_", "cmd_", "ack_"))
        },
    )
