"""The app against the strict shim: what a real PX4 and ArduCopter did (issue 16 #1, #2, #6).

- #2: a cold PX4 answers ARM with TEMPORARILY_REJECTED until its estimator has aligned
  (4.3 s on the real one); the pymavlink backend asks again until its timeout.
- #1: PX4 moves HOME_POSITION's altitude after take-off; the app's height must stay the
  vehicle's height above the ground it took off from, with both backends.
- #6: every mission ends in LAND, where ArduCopter refuses to arm; the next mission must
  switch to GUIDED first, as a ground station does (both backends: MAVSDK's own choice,
  BRAKE, does not arm either).
- PX4 accepts OFFBOARD without setpoints and stays put: only the HEARTBEAT says the mode;
  after an offboard-loss landing it waits, disarmed, in OFFBOARD (the user's last mode).

The real shim (``Simulator`` in this process, plain world, no camera) on MAVLink instances
103-110 and 128-129, the real backends over UDP.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from i2s_flight.autopilot import open_autopilot
from sitl.sim import SimConfig, Simulator

SPEED = 4.0
PREARM_S = 6.0  # sim s; at 1.5x the link is up well inside it


def _sim(instance: int, autopilot: str, **kw: object) -> Simulator:
    cfg = SimConfig(
        world="plain",
        seed=7,
        autopilot=autopilot,
        instance=instance,
        camera=None,
        zenoh_endpoint=None,
        **{"speed": SPEED, **kw},  # type: ignore[arg-type]
    )
    return Simulator(cfg)


@pytest.fixture
def cold_px4() -> Iterator[Simulator]:
    with _sim(103, "px4", prearm_s=PREARM_S, speed=1.5) as s:
        yield s
    assert s.error is None


async def test_a_cold_px4_is_armed_once_its_prearm_checks_pass(
    cold_px4: Simulator, caplog: pytest.LogCaptureFixture
) -> None:
    ap = open_autopilot("mavlink", cold_px4.ports.api_url)
    try:
        await ap.connect(timeout_s=10.0)
        await ap.wait_ready(timeout_s=10.0)
        assert ap.telemetry().stamp_s < PREARM_S  # connected inside the pre-arm phase
        with caplog.at_level(logging.INFO, logger="i2s_flight.autopilot.mavlink"):
            await ap.arm(timeout_s=10.0)
        armed_at_s = ap.telemetry().stamp_s
    finally:
        await ap.close()
    assert armed_at_s >= PREARM_S
    said = [r.getMessage() for r in caplog.records]
    retry = [m for m in said if m.startswith("arm: MAV_RESULT_TEMPORARILY_REJECTED")]
    assert len(retry) == 1, said  # said once, with the autopilot's reason
    assert "Preflight Fail: heading estimate not stable" in retry[0]


async def test_a_px4_that_never_passes_says_why_it_refused(cold_px4: Simulator) -> None:
    from i2s_flight.autopilot.base import CommandDenied

    ap = open_autopilot("mavlink", cold_px4.ports.api_url)
    try:
        await ap.connect(timeout_s=10.0)
        with pytest.raises(CommandDenied) as err:
            await ap.arm(timeout_s=2.0)  # shorter than the pre-arm phase
    finally:
        await ap.close()
    assert "TEMPORARILY_REJECTED" in str(err.value)
    assert "heading estimate not stable" in str(err.value)


@pytest.mark.parametrize(("backend", "instance"), [("mavlink", 104), ("mavsdk", 105)])
async def test_height_stays_true_while_px4_moves_its_home(backend: str, instance: int) -> None:
    with _sim(instance, "px4", prearm_s=0.5) as sim:
        ap = open_autopilot(backend, sim.ports.api_url)
        try:
            await _airborne(ap, 2.0)
            errors, t0_sim_s, t0 = [], sim.t_s, time.monotonic()
            # 14 s of sim time in PX4's Hold after the take-off (counted in sim time: a
            # loaded machine runs the shim slower than SPEED)
            while sim.t_s - t0_sim_s < 14.0 and time.monotonic() - t0 < 60.0:
                # The autopilot's own height (its estimate: sitl/estimator.py), not SIH's truth.
                true_height_m = -float(sim.reported_state.p_ned_m[2])
                errors.append(abs(ap.telemetry().height_m - true_height_m))
                await _sleep(0.05)
            moved = sim.endpoint.home_drift.changes
            offset_m = sim.endpoint.home_drift.offset_z_m
            await ap.land(timeout_s=60.0, wait=True)
        finally:
            await ap.close()
    assert moved >= 3, moved  # home did move, as on the real PX4
    assert abs(offset_m) > 0.05
    # The height is the vehicle's, whatever home did (the margin is the telemetry's latency
    # against the estimate read here, under load).
    assert max(errors) < 0.25, (max(errors), offset_m)


@pytest.mark.parametrize(("backend", "instance"), [("mavlink", 106), ("mavsdk", 107)])
async def test_ardupilot_flies_a_second_mission_after_landing_in_land(
    backend: str, instance: int
) -> None:
    with _sim(instance, "ardupilot", prearm_s=1.0) as sim:
        ap = open_autopilot(backend, sim.ports.api_url)
        try:
            await ap.connect(timeout_s=10.0)
            await ap.wait_ready(timeout_s=15.0)
            for _ in range(2):  # two missions, one shim, one link
                await ap.arm(timeout_s=10.0)
                await ap.takeoff(1.5, timeout_s=30.0)
                await ap.land(timeout_s=60.0, wait=True)
                assert ap.telemetry().mode == "LAND" and not ap.telemetry().armed
            modes = [m.mode.name for m in sim.commander.mode_log]
        finally:
            await ap.close()
    assert modes.count("LAND") == 2, modes


async def _airborne(ap: Any, height_m: float) -> None:
    """Connect, wait until ready, arm (through the short pre-arm phase) and take off."""
    await ap.connect(timeout_s=10.0)
    await ap.wait_ready(timeout_s=15.0)
    await ap.arm(timeout_s=10.0)
    await ap.takeoff(height_m, timeout_s=30.0)


def _lose_setpoints(sim: Simulator) -> None:
    """From now on the shim never receives an offboard setpoint (a link that drops them,
    a wrong target id): what PX4 sees when nothing streams."""
    sim.commander.offboard_setpoint = lambda *a, **k: None  # type: ignore[method-assign]
    sim.commander.offboard_attitude = lambda *a, **k: None  # type: ignore[method-assign]


@pytest.mark.parametrize(("backend", "instance"), [("mavlink", 128), ("mavsdk", 129)])
async def test_an_accepted_offboard_is_not_offboard_until_the_heartbeat_says_so(
    backend: str, instance: int
) -> None:
    """Real PX4 answers OFFBOARD without setpoints with ACCEPTED and stays in Hold ("Switching
    to Offboard is currently not available"): the app must not believe the ACCEPTED."""
    from i2s_flight.autopilot.base import StateTimeout, wait_for_state
    from i2s_flight.types import BodyVelocityCommand

    with _sim(instance, "px4", prearm_s=0.5) as sim:
        ap = open_autopilot(backend, sim.ports.api_url)
        try:
            await _airborne(ap, 2.5)
            await wait_for_state(ap.telemetry, lambda t: t.mode == "HOLD", what="Hold", timeout_s=5)
            _lose_setpoints(sim)
            with pytest.raises(StateTimeout) as err:
                await ap.start_offboard(BodyVelocityCommand.hold(0.0), timeout_s=5.0)
            t = ap.telemetry()
            await ap.land(timeout_s=60.0, wait=True)
        finally:
            await ap.close()
    assert not t.offboard and t.mode == "HOLD", t.summary()
    assert "Switching to Offboard is currently not available" in str(err.value)
    assert all(m.mode.name != "OFFBOARD" for m in sim.commander.mode_log)


@pytest.mark.parametrize(("backend", "instance"), [("mavlink", 128), ("mavsdk", 129)])
async def test_after_a_failsafe_landing_from_offboard_the_next_arm_leaves_offboard(
    backend: str, instance: int
) -> None:
    """Offboard loss with no RC: "Failsafe activated", AUTO.RTL, landed and disarmed, and
    then PX4 shows the user's last mode, OFFBOARD, where it cannot arm without setpoints:
    the next mission's arm must switch to Hold first (both backends)."""
    from i2s_flight.autopilot.base import wait_for_state
    from i2s_flight.types import BodyVelocityCommand

    with _sim(instance, "px4", prearm_s=0.5) as sim:
        sim.params.set("RTL_RETURN_ALT", 2.5)
        ap = open_autopilot(backend, sim.ports.api_url)
        try:
            await _airborne(ap, 2.5)
            await ap.start_offboard(BodyVelocityCommand.hold(0.0), timeout_s=5.0)
            _lose_setpoints(sim)
            await wait_for_state(
                ap.telemetry, lambda t: t.mode == "RTL", what="failsafe RTL", timeout_s=5.0
            )
            await wait_for_state(
                ap.telemetry,
                lambda t: not t.armed and t.mode == "OFFBOARD",
                what="disarmed in OFFBOARD",
                timeout_s=30.0,
            )
            await ap.arm(timeout_s=10.0)
            t = ap.telemetry()
            await ap.disarm(timeout_s=5.0)
        finally:
            await ap.close()
    assert t.armed and t.mode == "HOLD", t.summary()
    reasons = [m.reason for m in sim.commander.mode_log]
    assert "failsafe: offboard loss" in reasons and "disarmed" in reasons


@pytest.mark.parametrize(("backend", "instance"), [("mavlink", 109), ("mavsdk", 110)])
async def test_a_cold_arducopter_without_home_is_not_ready_until_home_comes(
    backend: str, instance: int
) -> None:
    """A real ArduCopter sends no HOME_POSITION for ~20 s after boot: the backend says
    what is missing, keeps asking, and is ready (heights from the ground) once it comes."""
    from i2s_flight.autopilot import NotReady
    from sitl.estimator import EstimatorNoise

    # The estimate is exact here (the subject is home's timing; the strict estimator's
    # drift is flown by tests/sitl/test_estimator.py), so positions can be checked to 5 cm.
    with _sim(
        instance, "ardupilot", prearm_s=8.0, speed=1.5, estimator=EstimatorNoise.none()
    ) as sim:
        ap = open_autopilot(backend, sim.ports.api_url)
        try:
            await ap.connect(timeout_s=10.0)
            with pytest.raises(NotReady) as early:
                await ap.wait_ready(timeout_s=0.5)
            assert sim.t_s < sim.commander.realism.home_set_s
            await ap.wait_ready(timeout_s=20.0)
            t = ap.telemetry()
        finally:
            await ap.close()
    assert "no HOME_POSITION yet" in early.value.reasons, early.value.reasons
    assert abs(t.height_m) < 0.05 and np.all(np.abs(t.p_ned_m) < 0.05), t.summary()


async def _sleep(s: float) -> None:
    import asyncio

    await asyncio.sleep(s)


def test_the_shim_draws_its_prearm_time_per_seed_and_ideal_has_none() -> None:
    from sitl.realism import Realism

    a, b = Realism.for_sim("px4", 1), Realism.for_sim("px4", 2)
    assert 3.5 <= a.prearm_s <= 5.0 and 3.5 <= b.prearm_s <= 5.0 and a.prearm_s != b.prearm_s
    assert Realism.for_sim("px4", 1) == a  # same seed, same vehicle
    assert 8.0 <= Realism.for_sim("ardupilot", 1).prearm_s <= 12.0
    ideal = Realism.for_sim("px4", 1, ideal=True)
    assert ideal.prearm_s == 0.0 and not ideal.home_moves
    assert a.home_moves and not Realism.for_sim("ardupilot", 1).home_moves
    assert np.isfinite(a.prearm_s)
