"""The drone's runtime: the runtime core (:mod:`i2s_flight.app.runtime_core`) with the drone
as its robot: ``govern`` -> one setpoint through the autopilot.

Tasks (one asyncio TaskGroup around the mission, the core's):
1. Setpoint stream: at a fixed rate (default 20 Hz, up to 50 Hz) it sends the safety
   governor's output for the newest command, or hold (zero velocity) when no fresh command
   exists. It is the only path to the vehicle's offboard input.
2. Watchdog: camera stale (> 0.5 s) -> hold and flag the fault; position stale (> 0.5 s,
   its own age, whatever the HEARTBEATs say) -> the governor holds ("stale"), fault
   "position_stale" until positions come back; autopilot heartbeat lost (> 1.5 s) -> stop
   commanding and raise :class:`LinkLost`; the vehicle left the offboard mode while we
   commanded it (a pilot's switch, the autopilot's own failsafe) -> stop commanding, abort
   the mission with :class:`TakenOver` and leave the vehicle to the autopilot.
3. The camera pump: the newest frame for the skills (:mod:`i2s_flight.app.drone_timing`).
4. The mission itself, as a coroutine handed to :meth:`FlightRuntime.run`. Skills set
   commands with :meth:`FlightRuntime.command`; an abort (SIGINT, a fault) cancels the
   running skill through :meth:`FlightRuntime.abortable`.

Liveness (camera age, position age, heartbeat age, command age) is measured on the wall
clock, since a dead simulator stops its own clock too; durations inside skills use
:meth:`now`, the autopilot's time (sim time on the SITL).

Time: the clock the app handed the autopilot at construction (``Autopilot.clock``) is the
flight's: the wall, a paced lockstep SITL (``LockstepClock``) or a deterministic lockstep
SITL's frames (``DeterministicClock``). The runtime takes its timing from it, one strategy object
(:func:`~i2s_flight.app.drone_timing.timing_for`), so the autopilot's waits and the
runtime's can never disagree.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np

from i2s_flight.app.ack_pacer import AckPacer
from i2s_flight.app.drone_timing import camera_pump, timing_for

# FlightFault, LinkLost and Aborted are part of this module's API (re-exported).
from i2s_flight.app.fault_scope import Aborted as Aborted
from i2s_flight.app.fault_scope import FlightFault as FlightFault
from i2s_flight.app.fault_scope import LinkLost as LinkLost
from i2s_flight.app.flightlog import FlightLog
from i2s_flight.app.runtime_core import RuntimeCore, StreamConfig
from i2s_flight.app.runtime_core import StreamStats as StreamStats
from i2s_flight.app.runtime_core import first_error as first_error
from i2s_flight.autopilot.base import Autopilot, AutopilotError, Telemetry
from i2s_flight.camera.base import Camera
from i2s_flight.command_source import CommandSource
from i2s_flight.frames import CameraMount, euler_to_matrix, make_transform, quat_to_matrix
from i2s_flight.safety import GovernorResult, SafetyLimits, VehicleSnapshot, govern
from i2s_flight.servo.dof import DofSpec, body_command_from_twist
from i2s_flight.types import BodyVelocityCommand, Frame, Twist

log = logging.getLogger(__name__)


class TakenOver(FlightFault):
    """The autopilot left the offboard mode (OFFBOARD, GUIDED) while the app commanded it:
    a pilot switched modes or a failsafe took over. The app stops commanding and does not
    land or switch modes afterwards: whoever took over keeps the vehicle."""


@dataclass(frozen=True)
class RuntimeConfig(StreamConfig):
    setpoint_rate_hz: float = 20.0
    heartbeat_lost_s: float = 1.5
    # An older position: the governor holds ("stale"), the fault is "position_stale". Its
    # own age, not the HEARTBEAT's: an estimate can freeze on a live link. Judged on the
    # camera's clock (see _position_stale): the wall, or sim time in lockstep.
    position_max_age_s: float = 0.5
    # On a frame clock: the wall backstop for a frame's telemetry to arrive (a loaded box).
    # The camera's wall backstop is camera_stale_backstop_s there; how long one frame may
    # wait for the skills is the FrameClock's settle_s.
    telemetry_sync_s: float = 10.0

    def __post_init__(self) -> None:
        self._check(
            "setpoint_rate_hz", 50.0, ("heartbeat_lost_s", "position_max_age_s", "telemetry_sync_s")
        )


class FlightRuntime(RuntimeCore[BodyVelocityCommand]):
    """The drone's :class:`~mission_skills.skill.RobotRuntime`."""

    stream_name = "setpoint-stream"

    def __init__(
        self,
        autopilot: Autopilot,
        camera: Camera | None,
        limits: SafetyLimits,
        flightlog: FlightLog | None = None,
        config: RuntimeConfig | None = None,
        wall: Callable[[], float] = time.monotonic,
        keep_intervals: bool = False,
        T_body_cam: np.ndarray | None = None,
    ) -> None:
        self.autopilot = autopilot
        # The camera mount, for the controllers' 4-DoF solve (default: the standard mount).
        self.T_body_cam = CameraMount().T_body_cam if T_body_cam is None else T_body_cam
        self.limits = limits
        self.config: RuntimeConfig = config or RuntimeConfig()
        self._init_core(camera, flightlog, self.config.setpoint_rate_hz, wall, keep_intervals)
        self._last_sent: BodyVelocityCommand | None = None
        self._offboard = False
        self.taken_over: str | None = None  # the mode the autopilot left offboard for
        self.position_fault = False
        self.last_result: GovernorResult | None = None
        self._frame: Frame | None = None  # the newest frame
        self._frame_cond = asyncio.Condition()  # its waiters
        self._consumers = 0  # skills that acknowledge the frames they read
        self._ack_pacer = AckPacer()  # unread frames are acknowledged at real time
        self.telemetry_sync_misses = 0  # frame clock: frames whose telemetry came late
        self.timing = timing_for(self, autopilot.clock)

    def _adopt(self, task: Any) -> None:
        self.timing.adopt(task)

    @property
    def frame_clocked(self) -> bool:
        """The flight runs on the simulator's frames (a deterministic lockstep SITL)."""
        return self.timing.frame_clocked

    # --- time -------------------------------------------------------------------------
    def now(self) -> float:
        """Autopilot time (sim time on the SITL; the frame's stamp on a frame clock);
        wall time until telemetry arrives."""
        t = self.timing.frame_s()
        if math.isfinite(t):
            return t
        t = self.autopilot.telemetry().stamp_s
        return float(t) if math.isfinite(t) else self._wall()

    def _age_now(self) -> float:
        return self.timing.age_now()

    def _streams_on_wall(self) -> bool:
        return self.timing.streams_on_wall

    async def sleep(self, duration_s: float, poll_s: float = 0.02) -> None:
        """Sleep ``duration_s`` on the autopilot's clock."""
        end = self.now() + duration_s
        while self.now() < end:
            self.check()
            await self.tick(poll_s)

    async def tick(self, period_s: float) -> None:
        """A skill's refresh wait: ``period_s`` of wall time, or one frame on a frame clock."""
        await self.timing.tick(period_s)

    # --- commands ---------------------------------------------------------------------
    def command(self, cmd: BodyVelocityCommand) -> None:
        """The newest desired command; the stream governs and sends it until it ages out."""
        self._set_command(cmd)

    def hold(self, source: str = CommandSource.HOLD) -> None:
        self.command(BodyVelocityCommand.hold(self.now(), source))

    @property
    def offboard(self) -> bool:
        return self._offboard

    # --- the robot-agnostic surface (mission_skills.skill.RobotRuntime) ------------------
    @property
    def engaged(self) -> bool:
        return self._offboard

    async def engage(self) -> None:
        """Commands reach a multirotor in offboard only: enter it (if not already in)."""
        if not self._offboard:
            await self.enter_offboard()

    def command_twist(self, twist: Twist, source: str) -> None:
        """A 4-DoF controller's "body_frd" twist as the body velocity command."""
        cmd = body_command_from_twist(twist, self.now(), source)
        if not (np.all(np.isfinite(cmd.v_level_frd_m_s)) and math.isfinite(cmd.yaw_rate_rad_s)):
            raise ValueError(f"command_twist: non-finite command {cmd}")
        self.command(cmd)

    def servo_dof(self) -> DofSpec:
        return DofSpec.multirotor4(self.T_body_cam)

    def servo_attitude(self) -> np.ndarray | None:
        """R_level_body: the current roll/pitch (the body relative to its yaw-aligned level
        frame), for the controllers' 4-DoF Jacobian; None without a finite attitude."""
        q = self.autopilot.telemetry().q_ned_frd
        if not np.all(np.isfinite(q)):
            return None
        R = quat_to_matrix(q)
        yaw = math.atan2(R[1, 0], R[0, 0])
        return euler_to_matrix(0.0, 0.0, yaw).T @ R

    def camera_pose(self) -> np.ndarray | None:
        """T_ned_cam from the autopilot's attitude and local position and the mount; None
        without both."""
        t = self.autopilot.telemetry()
        if not (np.all(np.isfinite(t.q_ned_frd)) and np.all(np.isfinite(t.p_ned_m))):
            return None
        return make_transform(quat_to_matrix(t.q_ned_frd), t.p_ned_m) @ self.T_body_cam

    def servo_velocity(self) -> np.ndarray | None:
        """The vehicle's velocity in the servo's DoF (yaw-aligned level frame, m/s, and yaw
        rate, rad/s) from the autopilot's estimate; the yaw rate is the one last commanded
        (telemetry carries no rates). None without a finite velocity."""
        t = self.autopilot.telemetry()
        v, yaw = np.asarray(t.v_ned_m_s, dtype=np.float64), t.yaw_rad
        if not (np.all(np.isfinite(v)) and math.isfinite(yaw)):
            return None
        v_level = euler_to_matrix(0.0, 0.0, yaw).T @ v  # NED -> the yaw-aligned level frame
        rate = self._cmd.yaw_rate_rad_s if self._cmd is not None else 0.0
        return np.array([*v_level, rate])

    def aux_frames(self) -> tuple[Frame, ...]:
        return ()

    async def outcome(self) -> dict[str, Any] | None:
        return None  # the SITL's judge writes its record; the app reads it at the end

    async def safe_end(self, hold_before_land_s: float = 1.0) -> str:
        """After a failed step: hold (zero velocity through the governor) for a moment,
        leave offboard, land and wait for the ground. With the link lost nothing is sent."""
        if self.link_lost:
            return "link lost: nothing sent"
        if self.taken_over is not None:
            return f"left to the autopilot ({self.taken_over}): nothing sent"
        self.clear_abort()
        try:
            t = self.autopilot.telemetry()
            if not t.in_air and not t.armed:
                return "on the ground"
            if self._offboard:
                self.hold(CommandSource.HOLD)
                await self.sleep(hold_before_land_s)
                await self.leave_offboard()
            await self.autopilot.land(wait=True)
            return "held, then landed"
        except (AutopilotError, FlightFault, TimeoutError) as e:
            if isinstance(e, LinkLost):
                return "link lost while landing"
            log.error("safe end failed: %s", e)
            return f"landing failed: {e}"

    async def enter_offboard(self) -> None:
        start = CommandSource.ENTER_OFFBOARD
        self.hold(start)
        await self.autopilot.start_offboard(BodyVelocityCommand.hold(self.now(), start))
        self._last_sent = BodyVelocityCommand.hold(self.now())
        self._offboard = True
        self._event("offboard started")

    async def leave_offboard(self) -> None:
        self._offboard = False
        self._cmd = None
        if not self.link_lost:
            await self.autopilot.stop_offboard()
        self._event("offboard stopped")

    # --- frames (the timing's: drone_timing) --------------------------------------------
    async def next_frame(self, after_index: int = -1, timeout_s: float | None = None) -> Frame:
        """The newest frame with an index above ``after_index`` (latest-frame semantics).

        Raises CameraTimeout when none comes within ``timeout_s`` (default: the stale limit).
        Call :meth:`frame_done` once the frame is handled (lockstep sims wait for it).
        """
        return await self.timing.next_frame(after_index, timeout_s)

    @property
    def latest_frame(self) -> Frame | None:
        return self._frame

    def frame_done(self, frame: Frame) -> None:
        """The skill is done with ``frame``; on a frame clock the pump acknowledges it
        once every skill waits again (so this only matters in plain lockstep)."""
        if self.camera is not None:
            self.timing.frame_done(self.camera, frame)

    @contextmanager
    def consume_frames(self) -> Iterator[None]:
        """``with rt.consume_frames():`` - frames are acknowledged by the consumer, not the pump."""
        self._consumers += 1
        try:
            yield
        finally:
            self._consumers -= 1
            self._ack_pacer.reset()  # the next unread frame starts pacing afresh

    def _pump(self) -> Any:
        return None if self.camera is None else camera_pump(self)

    def _mission_started(self, mission: asyncio.Task[None]) -> None:
        self.timing.join(mission)  # before the pump's first frame

    def _mission_ending(self) -> None:
        self.timing.leave()

    # --- telemetry for the governor ---------------------------------------------------
    def snapshot(self) -> VehicleSnapshot | None:
        """What the governor may trust, or None (it holds): no link or a stale position."""
        t: Telemetry = self.autopilot.telemetry()
        if t.heartbeat_age_s > self.config.heartbeat_lost_s or self._position_stale(t)[0]:
            return None
        if not (np.all(np.isfinite(t.p_ned_m)) and math.isfinite(t.yaw_rad)):
            return None
        return VehicleSnapshot(
            p_ned_m=t.p_ned_m,
            yaw_rad=t.yaw_rad,
            v_ned_m_s=t.v_ned_m_s,
            in_air=t.in_air,
            stamp_s=t.stamp_s,
        )

    def _position_stale(self, t: Telemetry) -> tuple[bool, str]:
        """(stale?, why): the position's age, on the camera's clock. The wall in flight; on
        a frame clock or with camera_stale_clock "sim", the sim time from the position's
        stamp to the newest frame's (a lockstep simulator's streams stand still while it
        waits for the app, so the wall would cry wolf), with the camera's wall backstop."""
        cfg = self.config
        limit = cfg.position_max_age_s
        frame = self._frame
        if frame is None or not self.timing.position_on_sim():
            return not t.position_age_s <= limit, (
                f"no position for {t.position_age_s:.2f} s (limit {limit} s)"
            )
        if not t.position_age_s <= cfg.camera_stale_backstop_s:
            return True, (
                f"no position for {t.position_age_s:.2f} s of wall time "
                f"(backstop {cfg.camera_stale_backstop_s} s)"
            )
        sim_age_s = frame.stamp_s - t.position_stamp_s
        return not sim_age_s <= limit, (
            f"no position for {sim_age_s:.2f} s of sim time (limit {limit} s)"
        )

    def _camera_sim_age_s(self) -> float | None:
        return self.timing.camera_sim_age_s(super()._camera_sim_age_s)

    # --- the stream and the watchdog (the core's) ---------------------------------------
    async def _send_one(self, dt_s: float) -> None:
        cmd = self._fresh_command()
        requested = (
            cmd if cmd is not None else BodyVelocityCommand.hold(self.now(), "no_fresh_command")
        )
        # The stream checks the camera's age itself: the hold must not wait for the watchdog.
        stale = self.camera_fault or self.timing.camera_too_old()
        if self._held_for_staleness(requested.source, stale):
            requested = BodyVelocityCommand.hold(self.now(), CommandSource.CAMERA_STALE)
        result = govern(requested, self._last_sent, dt_s, self.snapshot(), self.limits)
        await self.autopilot.send_velocity_body(result.command)
        self._last_sent = result.command
        self.last_result = result
        self.stream.count(result.clipped, cmd is not None)
        if self.log is not None:
            self.log.setpoint(requested, result)

    def _log_telemetry(self, flightlog: FlightLog) -> None:
        snap = self.snapshot()
        if snap is not None:
            flightlog.telemetry(snap)

    def _on_link_lost(self) -> None:
        self._offboard = False

    async def _watch(self) -> None:
        self._check_link(
            self.autopilot.telemetry().heartbeat_age_s,
            self.config.heartbeat_lost_s,
            "autopilot HEARTBEAT",
        )
        self._watch_mode(self.autopilot.telemetry())
        # The stream holds at once (snapshot() is None); this records the fault.
        stale, why = self._position_stale(self.autopilot.telemetry())
        self.position_fault = self._flag(
            self.position_fault, stale, why, "position_stale", "position", hold=False
        )
        if await self._watch_camera():
            async with self._frame_cond:
                self._frame_cond.notify_all()  # waiters on the sim clock give up now

    def _watch_mode(self, t: Telemetry) -> None:
        """While we command it, the vehicle stays in offboard (entering it was confirmed
        from the HEARTBEAT, and leaving it goes through :meth:`leave_offboard`); any other
        mode means someone else took over: nothing more is sent, the mission is aborted."""
        if not self._offboard or self.link_lost or t.offboard or self.taken_over is not None:
            return
        self._offboard = False  # the stream sends only while engaged
        self._cmd = None
        self.taken_over = t.mode or "another mode"
        f = TakenOver(
            "taken_over",
            f"the autopilot left offboard for {self.taken_over} (a pilot's switch or a "
            "failsafe): no more setpoints, the vehicle is left to it",
        )
        self.faults.append(f)
        if self.log is not None:
            self.log.fault(str(f))
        log.warning("%s", f)
        self.abort(str(f))
