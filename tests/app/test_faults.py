"""Faults, each as a test, against the real shim (real MAVLink over UDP, real Zenoh).

1. The camera stops mid-servo (the shim keeps flying and talking MAVLink): the first
   setpoint more than 0.5 s after the last frame is a hold, then the vehicle lands.
2. The foresight never answers: the skill aborts after its timeout, the vehicle held
   meanwhile, then it lands; the hung request was cancelled.
3. The MAVLink link is cut (the shim is stopped and its socket closed): LinkLost within
   1.5 s + the watchdog period of the last HEARTBEAT, and nothing is sent after it.

MAVLink instances 154-159, Zenoh TCP 17810-17819.
"""

from __future__ import annotations

import asyncio
import socket
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink2

from i2s_flight.app.runtime import LinkLost, RuntimeConfig
from tests.app._flight import (
    Flight,
    NeverForesight,
    fly,
    is_zero,
    mission_yaml,
    running_sim,
    vec,
    wait_for,
)

#: A setpoint's log line is written just after the stream decided it; under load (the shim
#: shares this process) the write can lag the decision by a GIL switch.
LOG_LAG_S = 0.02


def _assert_landed(sim: Any) -> None:
    st = sim.vehicle.state
    assert not sim.commander.armed, "the vehicle should end disarmed"
    assert st.on_ground and not st.crashed, f"the vehicle should end on the ground: {st.p_ned_m}"


def _assert_hold_then_land(flight: Flight) -> None:
    report = flight.report
    assert report is not None, f"the mission did not end normally: {flight.error!r}"
    assert not report.ok
    assert report.safe_end == "held, then landed", report.safe_end
    events = [r["message"] for r in flight.records("event")]
    assert "offboard stopped" in events
    # Nothing is streamed once offboard is left for the landing.
    t_stop = next(r["t_s"] for r in flight.records("event") if r["message"] == "offboard stopped")
    assert all(r["t_s"] <= t_stop for r in flight.setpoints())


async def test_camera_stops_mid_servo_holds_within_half_a_second_then_lands(tmp_path: Path) -> None:
    steps = """\
  - skill: takeoff
    alt_m: 1.0
  - skill: imagine_servo
    prompt: "drift a little to the side"
    eps_phi: 0.001
    eps_p: 0.001
    servo_max_steps: 100000
    subgoal_budget: 2
    timeout_s: 120
  - skill: land
"""
    marks: dict[str, float] = {}
    with running_sim(154, zenoh_port=17810) as sim:

        async def stop_camera(flight: Flight) -> None:
            def servoing() -> bool:
                return any(
                    kw.get("status") == "servoing" and kw.get("step", 0) >= 5
                    for _, kw in flight.progress
                )

            await wait_for(servoing, 60.0, "five servo steps")
            sim.camera_paused = True  # frames stop; MAVLink and physics go on
            marks["paused"] = time.monotonic()
            await asyncio.sleep(0.2)  # any frame already on the wire has arrived by now
            assert flight.camera is not None
            marks["last_frame"] = time.monotonic() - flight.camera.age_s()

        text = mission_yaml(
            steps, instance=154, zenoh_port=17810, foresight="foresight: {backend: test-echo}"
        )
        flight = await fly(text, tmp_path, chaos=stop_camera)
        _assert_landed(sim)

    _assert_hold_then_land(flight)
    assert flight.report is not None
    assert (
        "imagine_servo failed" in flight.report.failure and "no new frame" in flight.report.failure
    )
    t_last = marks["last_frame"]
    assert t_last <= marks["paused"] + 0.05
    servo = flight.records("servo")
    assert len(servo) >= 5
    setpoints = flight.setpoints()
    # Mid-servo: the controller's commands were being streamed up to the last frame.
    assert any(
        r["source"] == "servo" and not is_zero(r["requested"])
        for r in setpoints
        if r["t_s"] <= t_last
    )
    after = [r for r in setpoints if r["t_s"] > t_last + 0.5 + LOG_LAG_S]
    assert after, "nothing streamed after the camera stopped"
    first = after[0]
    assert is_zero(first["requested"]), (
        f"first setpoint 0.5 s after the last frame is not a hold: {first}"
    )
    assert first["t_s"] - t_last <= 0.5 + LOG_LAG_S + 0.06, "the stream stalled instead of holding"
    assert all(is_zero(r["requested"]) for r in after), (
        "a non-hold command after the camera stopped"
    )
    # The governor ramps the sent velocity down (slew limit), never up, and reaches zero.
    speeds = [float(np.linalg.norm(vec(r["sent"])[:3])) for r in after]
    assert all(b <= a + 1e-9 for a, b in zip(speeds, speeds[1:], strict=False)), speeds
    limits = flight.mission.limits
    ramp_s = limits.max_speed_xy_m_s / limits.max_accel_m_s2 + 0.15
    assert all(is_zero(r["sent"]) for r in after if r["t_s"] > first["t_s"] + ramp_s)
    faults = [r["message"] for r in flight.records("fault")]
    assert any(m.startswith("camera_stale") for m in faults), faults


async def test_foresight_that_never_answers_aborts_the_skill_holds_then_lands(
    tmp_path: Path,
) -> None:
    steps = """\
  - skill: takeoff
    alt_m: 1.0
  - skill: imagine_servo
    prompt: "cross the door"
    timeout_s: 120
  - skill: land
"""
    foresight = "foresight:\n  backend: test-never\n  options: {timeout_s: 1.0}"
    with running_sim(155, zenoh_port=17811) as sim:
        text = mission_yaml(steps, instance=155, zenoh_port=17811, foresight=foresight)
        truth: list[tuple[float, np.ndarray]] = []  # (monotonic s, the vehicle's true p)
        done = threading.Event()

        def watch() -> None:  # the flight log's clock is time.monotonic (tests/app/_flight)
            while not done.wait(0.02):
                truth.append((time.monotonic(), sim.vehicle.state.p_ned_m.copy()))

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        try:
            flight = await fly(text, tmp_path)
        finally:
            done.set()
            watcher.join()
        _assert_landed(sim)

    _assert_hold_then_land(flight)
    assert flight.report is not None
    assert "no subgoal within 1.0 s" in flight.report.failure, flight.report.failure
    never = NeverForesight.built[-1]
    assert flight.foresight is never  # built by name through the registry and the wiring
    assert (never.started, never.cancelled, never.closed) == (1, 1, True)
    t_imagine = flight.first_progress(skill="imagine_servo", status="imagining")
    t_fault = next(
        r["t_s"] for r in flight.records("fault") if r["message"].startswith("foresight")
    )
    assert 1.0 <= t_fault - t_imagine <= 1.6, t_fault - t_imagine
    # While it waited for the subgoal, the vehicle held: zero requested, zero sent, no drift.
    waiting = [r for r in flight.setpoints() if t_imagine <= r["t_s"] <= t_fault]
    assert len(waiting) >= 15, len(waiting)  # the stream went on at 20 Hz
    assert all(is_zero(r["requested"]) and is_zero(r["sent"]) for r in waiting)
    # The vehicle itself: the reported position is the autopilot's estimate, which on the
    # strict shim wanders by itself as a real EKF's does (sitl/estimator.py).
    positions = np.array([p for t, p in truth if t_imagine <= t <= t_fault])
    assert len(positions) >= 3
    assert float(np.max(np.linalg.norm(positions - positions[0], axis=1))) < 0.15


class _Listener:
    """Binds the shim's API port once the shim is gone: whatever the app still sends lands here."""

    def __init__(self, port: int) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.received: list[tuple[float, str]] = []
        self._stop = threading.Event()
        self._mav = mavlink2.MAVLink(None)
        self._mav.robust_parsing = True
        self._thread = threading.Thread(target=self._run, name="listener", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                data = self.sock.recv(4096)
            except OSError:
                continue
            t = time.monotonic()
            for msg in self._mav.parse_buffer(data) or []:
                self.received.append((t, msg.get_type()))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sock.close()


COMMANDS = {"SET_POSITION_TARGET_LOCAL_NED", "COMMAND_LONG", "COMMAND_INT", "SET_MODE", "PARAM_SET"}


async def test_link_cut_raises_link_lost_in_time_and_nothing_is_sent_after(tmp_path: Path) -> None:
    steps = """\
  - skill: takeoff
    alt_m: 1.0
  - skill: hold
    duration_s: 60
  - skill: land
"""
    marks: dict[str, float] = {}
    listeners: list[_Listener] = []
    config = RuntimeConfig()
    with running_sim(156, zenoh_port=17812) as sim:

        async def cut_link(flight: Flight) -> None:
            await wait_for(
                lambda: any(kw.get("skill") == "hold" for _, kw in flight.progress),
                60.0,
                "the hold step",
            )
            await asyncio.sleep(0.3)
            await asyncio.to_thread(
                sim.stop
            )  # the shim is gone: no more HEARTBEATs, its port is closed
            marks["cut"] = time.monotonic()
            listeners.append(_Listener(sim.ports.api_local))
            marks["sent_at_cut"] = flight.rt.stream.sent
            await asyncio.sleep(30.0)  # LinkLost ends the flight long before this

        text = mission_yaml(steps, instance=156, zenoh_port=17812)
        try:
            flight = await fly(text, tmp_path, chaos=cut_link, config=config)
            await asyncio.sleep(0.3)  # anything sent late would have arrived by now
        finally:
            for listener in listeners:
                listener.close()

    assert isinstance(flight.error, LinkLost), (
        f"expected LinkLost, got {flight.error!r} / {flight.report}"
    )
    assert flight.rt.link_lost
    lost = [r for r in flight.records("fault") if r["message"].startswith("link_lost")]
    assert len(lost) == 1, lost
    t_lost = lost[0]["t_s"]
    # Detected within the heartbeat limit plus one watchdog period of the last HEARTBEAT
    # (which came at most that long before the cut).
    age_s = float(lost[0]["message"].split("HEARTBEAT for ")[1].split(" s")[0])
    limit_s = config.heartbeat_lost_s + config.watchdog_period_s
    # (the message rounds to 0.01 s, so an age just over the limit can read as the limit)
    assert config.heartbeat_lost_s <= age_s <= limit_s + 0.05, lost[0]["message"]
    assert 0.0 < t_lost - marks["cut"] <= limit_s + 0.05
    # Nothing after it: no setpoint in the log, none counted, none (nor any command) on the wire.
    assert all(r["t_s"] < t_lost for r in flight.setpoints())
    (listener,) = listeners
    on_wire = [(t, kind) for t, kind in listener.received if kind in COMMANDS]
    assert any(t < t_lost for t, _ in on_wire), (
        "the listener saw none of the setpoints streamed before the loss"
    )
    late = [(round(t - t_lost, 3), kind) for t, kind in on_wire if t > t_lost + 0.005]
    assert not late, f"sent after LinkLost: {late}"
    assert flight.rt.stream.sent - marks["sent_at_cut"] == sum(
        1 for t, k in on_wire if k == "SET_POSITION_TARGET_LOCAL_NED"
    )
