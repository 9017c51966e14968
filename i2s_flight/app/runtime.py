"""The companion app's runtime: one asyncio TaskGroup around the mission.

Tasks:
1. Setpoint stream: at a fixed rate (default 20 Hz, up to 50 Hz) it sends the safety
   governor's output for the newest command, or hold (zero velocity) when no fresh command
   exists. It is the only path to the vehicle's offboard input.
2. Watchdog: camera stale (> 0.5 s) -> hold and flag the fault; position stale (> 0.5 s,
   its own age, whatever the HEARTBEATs say) -> the governor holds ("stale"), fault
   "position_stale" until positions come back; autopilot heartbeat lost (> 1.5 s) -> stop
   commanding and raise :class:`LinkLost`.
3. The mission itself, as a coroutine handed to :meth:`FlightRuntime.run`. Skills set
   commands with :meth:`FlightRuntime.command`; an abort (SIGINT, a fault) cancels the
   running skill through :meth:`FlightRuntime.abortable`.

Liveness (camera age, position age, heartbeat age, command age) is measured on the wall
clock, since a dead simulator stops its own clock too; durations inside skills use
:meth:`now`, the autopilot's time (sim time on the SITL).

Frame clock (``RuntimeConfig.frame_clock``, for a deterministic lockstep SITL only): the
whole flight runs on the simulator's frames (:mod:`i2s_flight.frame_clock`). For each
frame the camera pump waits until the autopilot's telemetry has reached the frame's
stamp, wakes every waiting skill, lets each take its decision and wait again, sends
the one governed setpoint for that frame, and only then acknowledges the frame. The
wall-clock stream stays idle; command, camera and position age count in sim time, with
wall-clock backstops. The same seed then flies the same flight on any machine.
"""

from __future__ import annotations

import asyncio
import logging
import math
import sys
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import numpy as np

from i2s_flight.app.ack_pacer import AckPacer

# FlightFault, LinkLost and Aborted are part of this module's API (re-exported).
from i2s_flight.app.fault_scope import Aborted as Aborted
from i2s_flight.app.fault_scope import FaultScope
from i2s_flight.app.fault_scope import FlightFault as FlightFault
from i2s_flight.app.fault_scope import LinkLost as LinkLost
from i2s_flight.app.flightlog import FlightLog
from i2s_flight.autopilot.base import Autopilot, AutopilotError, Telemetry
from i2s_flight.camera.base import Camera, CameraError, CameraTimeout
from i2s_flight.frame_clock import FrameClock
from i2s_flight.frames import CameraMount, euler_to_matrix, make_transform, quat_to_matrix
from i2s_flight.safety import GovernorResult, SafetyLimits, VehicleSnapshot, govern
from i2s_flight.servo.dof import DofSpec, body_command_from_twist
from i2s_flight.types import BodyVelocityCommand, Frame, Twist

if sys.version_info >= (3, 11):
    from asyncio import TaskGroup
else:  # pragma: no cover - exercised on 3.10 only
    from exceptiongroup import BaseExceptionGroup
    from taskgroup import TaskGroup

log = logging.getLogger(__name__)
T = TypeVar("T")


@dataclass(frozen=True)
class RuntimeConfig:
    setpoint_rate_hz: float = 20.0
    camera_stale_s: float = 0.5
    # "wall": frame age on the wall clock. "sim": on the autopilot's clock, for lockstep
    # simulators: they advance only as frames are acknowledged, so a starved CPU stalls
    # the camera and the vehicle together and the wall clock would cry wolf; a camera
    # that stops while the simulation runs on still ages in sim time. A wall backstop
    # catches a simulator that froze altogether.
    camera_stale_clock: str = "wall"
    camera_stale_backstop_s: float = 10.0
    heartbeat_lost_s: float = 1.5
    command_max_age_s: float = 0.5  # a command not refreshed for this long is replaced by hold
    # An older position: the governor holds ("stale"), the fault is "position_stale". Its
    # own age, not the HEARTBEAT's: an estimate can freeze on a live link. Judged on the
    # camera's clock (see _position_stale): the wall, or sim time in lockstep.
    position_max_age_s: float = 0.5
    watchdog_period_s: float = 0.05
    telemetry_log_period_s: float = 0.2  # telemetry lines in the flight log (wall)
    # The flight on a deterministic lockstep simulator's frames (module docstring). The
    # camera's wall backstop is then camera_stale_backstop_s, and frame_settle_s bounds
    # how long one frame may wait for the skills (imagining a subgoal included).
    frame_clock: bool = False
    frame_settle_s: float = 120.0
    telemetry_sync_s: float = 10.0  # wall backstop for a frame's telemetry to arrive (a loaded box)
    # Plain lockstep: acknowledge the frames a skill reads no faster than the wall clock
    # either (unread frames always are). The setpoint stream and the watchdog run on the
    # wall while the autopilot's timers (offboard loss: 1 s) run on sim time; a servo
    # faster than real time let the sim run 4-15x, a few setpoints per simulated second,
    # and lossy links then tripped the offboard-loss failsafe (the soak). Off by default:
    # flights on a clean loopback link keep the speed of lockstep.
    lockstep_real_time: bool = False

    def __post_init__(self) -> None:
        if not 1.0 <= self.setpoint_rate_hz <= 50.0:
            raise ValueError(
                f"RuntimeConfig.setpoint_rate_hz: expected 1..50 Hz, got {self.setpoint_rate_hz}"
            )
        if self.camera_stale_clock not in ("wall", "sim"):
            raise ValueError(
                f"RuntimeConfig.camera_stale_clock: expected wall or sim, got {self.camera_stale_clock!r}"
            )
        for name in (
            "camera_stale_s",
            "camera_stale_backstop_s",
            "heartbeat_lost_s",
            "command_max_age_s",
            "position_max_age_s",
            "frame_settle_s",
            "telemetry_sync_s",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"RuntimeConfig.{name}: must be > 0, got {v}")


@dataclass
class StreamStats:
    sent: int = 0
    intervals_s: list[float] = field(default_factory=list)
    clipped: int = 0
    holds: int = 0


class FlightRuntime(FaultScope):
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
        self.camera = camera
        self.limits = limits
        self.log = flightlog
        self.config = config or RuntimeConfig()
        self._wall = wall
        self._cmd: BodyVelocityCommand | None = None
        self._cmd_t = -math.inf  # when the command was set, on the age clock (_age_now)
        self._last_sent: BodyVelocityCommand | None = None
        self._offboard = False
        self._init_fault_scope()
        self.camera_fault = False
        self.position_fault = False
        self.link_lost = False
        self.stream = StreamStats()
        self._keep_intervals = keep_intervals
        self.last_result: GovernorResult | None = None
        self._frame: Frame | None = None
        self._frame_cond = asyncio.Condition()
        self._consumers = 0
        self._ack_pacer = AckPacer()  # unread frames are acknowledged at real time
        self._stopping = False  # run() is ending: the camera pump returns
        self.frames: FrameClock | None = None
        if self.config.frame_clock:
            self.frames = self._frame_clock_for(autopilot, camera)
        self.telemetry_sync_misses = 0  # frame clock: frames whose telemetry came late

    def _frame_clock_for(self, autopilot: Autopilot, camera: Camera | None) -> FrameClock:
        if camera is None or not getattr(camera, "lockstep", False):
            raise ValueError(
                "RuntimeConfig.frame_clock: needs a lockstep camera (the frames are the "
                f"clock), got {type(camera).__name__ if camera else None}"
            )
        if not hasattr(autopilot, "clock"):
            raise ValueError(
                f"RuntimeConfig.frame_clock: the {getattr(autopilot, 'name', autopilot)!r} "
                "autopilot backend cannot wait on a frame clock; use autopilot: mavlink"
            )
        cfg = self.config
        return FrameClock(stall_s=cfg.camera_stale_backstop_s, settle_s=cfg.frame_settle_s)

    def _adopt(self, task: asyncio.Task[Any]) -> None:
        if self.frames is not None:
            self.frames.delegate(task)

    @property
    def frame_clocked(self) -> bool:
        """The flight runs on the simulator's frames (a deterministic lockstep SITL)."""
        return self.frames is not None

    # --- time -------------------------------------------------------------------------
    def now(self) -> float:
        """Autopilot time (sim time on the SITL; the frame's stamp on a frame clock);
        wall time until telemetry arrives."""
        if self.frames is not None and math.isfinite(self.frames.now_s()):
            return self.frames.now_s()
        t = self.autopilot.telemetry().stamp_s
        return float(t) if math.isfinite(t) else self._wall()

    def _age_now(self) -> float:
        """The clock command ages count on: sim time on a frame clock, else the wall."""
        return self.now() if self.frames is not None else self._wall()

    async def sleep(self, duration_s: float, poll_s: float = 0.02) -> None:
        """Sleep ``duration_s`` on the autopilot's clock."""
        end = self.now() + duration_s
        while self.now() < end:
            self.check()
            await self.tick(poll_s)

    async def tick(self, period_s: float) -> None:
        """A skill's refresh wait: ``period_s`` of wall time, or one frame on a frame clock."""
        if self.frames is not None:
            await self.frames.park()
        else:
            await asyncio.sleep(period_s)

    # --- commands ---------------------------------------------------------------------
    def command(self, cmd: BodyVelocityCommand) -> None:
        """The newest desired command; the stream governs and sends it until it ages out."""
        self._cmd = cmd
        self._cmd_t = self._age_now()

    def hold(self, source: str = "hold") -> None:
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
        if not (np.all(np.isfinite(cmd.v_body_frd_m_s)) and math.isfinite(cmd.yaw_rate_rad_s)):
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
        self.clear_abort()
        try:
            t = self.autopilot.telemetry()
            if not t.in_air and not t.armed:
                return "on the ground"
            if self._offboard:
                self.hold("hold")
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
        self.hold("enter_offboard")
        await self.autopilot.start_offboard(BodyVelocityCommand.hold(self.now(), "enter_offboard"))
        self._last_sent = BodyVelocityCommand.hold(self.now())
        self._offboard = True
        self._event("offboard started")

    async def leave_offboard(self) -> None:
        self._offboard = False
        self._cmd = None
        if not self.link_lost:
            await self.autopilot.stop_offboard()
        self._event("offboard stopped")

    # --- frames -----------------------------------------------------------------------
    async def next_frame(self, after_index: int = -1, timeout_s: float | None = None) -> Frame:
        """The newest frame with an index above ``after_index`` (latest-frame semantics).

        Raises CameraTimeout when none comes within ``timeout_s`` (default: the stale limit).
        Call :meth:`frame_done` once the frame is handled (lockstep sims wait for it).
        """
        if self.frames is not None:
            return await self._next_frame_on_frames(after_index)
        sim_clock = self.config.camera_stale_clock == "sim"
        if timeout_s is None:
            timeout_s = (
                self.config.camera_stale_backstop_s if sim_clock else self.config.camera_stale_s
            )
        timeout = timeout_s

        def ready() -> bool:
            f = self._frame
            fresh = f is not None and f.index > after_index and not self.camera_fault
            # On the sim clock the wall wait is only a backstop: the watchdog's fault ends it.
            return fresh or (sim_clock and self.camera_fault)

        async with self._frame_cond:
            try:
                await asyncio.wait_for(self._frame_cond.wait_for(ready), timeout)
            except TimeoutError:
                raise CameraTimeout(
                    f"no new frame after index {after_index} within {timeout:.2f} s"
                ) from None
            if self.camera_fault:
                raise CameraTimeout(
                    f"no new frame after index {after_index}: camera stale on the sim clock"
                )
            assert self._frame is not None
            return self._frame

    async def _next_frame_on_frames(self, after_index: int) -> Frame:
        while True:
            if self.camera_fault:
                raise CameraTimeout(f"no new frame after index {after_index}: camera stale")
            f = self._frame
            if f is not None and f.index > after_index:
                return f
            await self.frames.park()  # type: ignore[union-attr]

    @property
    def latest_frame(self) -> Frame | None:
        return self._frame

    def frame_done(self, frame: Frame) -> None:
        """The skill is done with ``frame``; on a frame clock the pump acknowledges it
        once every skill waits again (so this only matters in plain lockstep)."""
        if self.camera is not None and self.frames is None:
            if self.config.lockstep_real_time:
                self._ack_paced(frame)
            else:
                self.camera.done(frame)

    def _ack_delay_s(self, frame: Frame) -> float:
        """How long to hold back the acknowledgement of ``frame``: a lockstep camera's until
        the wall clock has caught up with its stamp (:class:`AckPacer`), else none."""
        if not getattr(self.camera, "lockstep", False):
            return 0.0
        return self._ack_pacer.delay_s(frame.stamp_s, self._wall())

    def _ack_paced(self, frame: Frame) -> None:
        """Acknowledge ``frame`` after :meth:`_ack_delay_s`; the skill goes on at once (in
        lockstep the next frame only comes after the acknowledgement)."""
        assert self.camera is not None
        delay_s = self._ack_delay_s(frame)
        if delay_s > 0.0:
            asyncio.get_running_loop().call_later(delay_s, self.camera.done, frame)
        else:
            self.camera.done(frame)

    def consume_frames(self) -> _Consumer:
        """``with rt.consume_frames():`` - frames are acknowledged by the consumer, not the pump."""
        return _Consumer(self)

    async def _camera_pump(self) -> None:
        assert self.camera is not None
        on_frame = self._pump_on_frames if self.frames is not None else self._pump_plain
        while not self._stopping:  # a flag too: some awaits swallow a cancel on Python < 3.12
            try:
                async for frame in self.camera.frames(timeout_s=1.0):
                    await on_frame(frame)
                    if self._stopping:
                        return
            except CameraTimeout:
                continue  # the watchdog reports staleness; keep listening
            except CameraError as e:
                self.fault("camera_error", str(e))
                await asyncio.sleep(0.2)
                continue
            # frames() ended: the camera was closed or a finite source ran out. Looping on
            # would spin without ever yielding to the loop; the watchdog reports the staleness.
            self._event("camera ended: no more frames")
            return

    async def _set_frame(self, frame: Frame) -> None:
        async with self._frame_cond:
            self._frame = frame
            self._frame_cond.notify_all()

    async def _pump_plain(self, frame: Frame) -> None:
        await self._set_frame(frame)
        if self._consumers == 0:
            assert self.camera is not None
            delay_s = self._ack_delay_s(frame)
            if delay_s > 0.0:
                await asyncio.sleep(delay_s)
            self.camera.done(frame)

    async def _pump_on_frames(self, frame: Frame) -> None:
        """The frame clock's step (module docstring): telemetry, wake, settle, setpoint, ack."""
        assert self.camera is not None and self.frames is not None
        previous = self._frame
        if previous is not None and frame.index <= previous.index:
            return  # the simulator sent a waiting frame again
        await self._await_telemetry(frame.stamp_s)
        await self._set_frame(frame)
        await self.frames.advance(frame.stamp_s)
        if self._offboard and not self.link_lost:
            dt_s = frame.stamp_s - previous.stamp_s if previous is not None else 0.0
            await self._send_one(dt_s if dt_s > 0 else 1.0 / self.config.setpoint_rate_hz)
        self.camera.done(frame)

    async def _await_telemetry(self, stamp_s: float) -> None:
        """Until the autopilot's telemetry reaches ``stamp_s`` (the SITL sends the frame's
        state just before the frame; ms stamps, truncated), or a wall backstop."""
        deadline = self._wall() + self.config.telemetry_sync_s
        while not self.autopilot.telemetry().stamp_s >= stamp_s - 0.0015:
            if self._wall() > deadline:
                self.telemetry_sync_misses += 1
                if self.telemetry_sync_misses <= 3:
                    log.warning(
                        "frame clock: no telemetry for the frame at %.3f s within %.1f s "
                        "(last %.3f s); deciding on older telemetry",
                        stamp_s,
                        self.config.telemetry_sync_s,
                        self.autopilot.telemetry().stamp_s,
                    )
                return
            await asyncio.sleep(0.0005)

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
        if frame is None or (self.frames is None and cfg.camera_stale_clock != "sim"):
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

    # --- the tasks --------------------------------------------------------------------
    async def _setpoint_stream(self) -> None:
        if self.frames is not None:
            return  # the frame pump sends one setpoint per frame
        period = 1.0 / self.config.setpoint_rate_hz
        next_wall = self._wall() + period
        last_wall: float | None = None
        while True:
            delay = next_wall - self._wall()
            if delay > 0:
                await asyncio.sleep(delay)
            now_wall = self._wall()
            # Absolute schedule: no drift; after a stall, resume instead of bursting.
            next_wall += period
            if next_wall < now_wall:
                next_wall = now_wall + period
            if not self._offboard or self.link_lost:
                last_wall = None
                continue
            await self._send_one(period if last_wall is None else now_wall - last_wall)
            if last_wall is not None and self._keep_intervals:
                self.stream.intervals_s.append(now_wall - last_wall)
            last_wall = now_wall

    async def _send_one(self, dt_s: float) -> None:
        fresh = (
            self._cmd is not None and self._age_now() - self._cmd_t <= self.config.command_max_age_s
        )
        requested = (
            self._cmd
            if fresh and self._cmd is not None
            else BodyVelocityCommand.hold(self.now(), "no_fresh_command")
        )
        # The stream checks the camera's age itself: the hold must not wait for the watchdog.
        stale = self.camera_fault or (
            self.frames is None
            and self.camera is not None
            and self.camera.age_s() > self.config.camera_stale_s
        )
        if stale and requested.source not in ("hold", "abort", "land", "skill_hold"):
            requested = BodyVelocityCommand.hold(self.now(), "camera_stale")
        result = govern(requested, self._last_sent, dt_s, self.snapshot(), self.limits)
        await self.autopilot.send_velocity_body(result.command)
        self._last_sent = result.command
        self.last_result = result
        self.stream.sent += 1
        if result.clipped:
            self.stream.clipped += 1
        if not fresh:
            self.stream.holds += 1
        if self.log is not None:
            self.log.setpoint(requested, result)

    async def _watchdog(self) -> None:
        cfg = self.config
        next_telemetry = self._wall()
        while True:
            await asyncio.sleep(cfg.watchdog_period_s)
            if self.log is not None and self._wall() >= next_telemetry:
                next_telemetry = self._wall() + cfg.telemetry_log_period_s
                snap = self.snapshot()
                if snap is not None:
                    self.log.telemetry(snap)
            hb = self.autopilot.telemetry().heartbeat_age_s
            if hb > cfg.heartbeat_lost_s and not self.link_lost:
                self.link_lost = True
                self._offboard = False
                f = LinkLost(
                    "link_lost",
                    f"no autopilot HEARTBEAT for {hb:.2f} s (limit {cfg.heartbeat_lost_s} s)",
                )
                self.faults.append(f)
                if self.log is not None:
                    self.log.fault(str(f))
                self.abort(str(f))
                raise f
            # The stream holds at once (snapshot() is None); this records the fault.
            stale, why = self._position_stale(self.autopilot.telemetry())
            if stale and not self.position_fault and self._offboard:
                self.position_fault = True
                self.fault("position_stale", why)
            elif not stale and self.position_fault:
                self.position_fault = False
                self._event("position back")
            if self.camera is not None:
                stale, age_text = self._camera_stale()
                if stale and not self.camera_fault and self._offboard:
                    self.camera_fault = True
                    self.hold("camera_stale")
                    self.fault("camera_stale", age_text)
                    async with self._frame_cond:
                        self._frame_cond.notify_all()  # waiters on the sim clock give up now
                elif not stale and self.camera_fault:
                    self.camera_fault = False
                    self._event("camera back")

    def _camera_stale(self) -> tuple[bool, str]:
        """(stale?, why) on the configured clock (see RuntimeConfig.camera_stale_clock)."""
        assert self.camera is not None
        cfg = self.config
        wall_age = self.camera.age_s()
        if self.frames is not None:  # frames are the clock: only a frozen simulator is stale
            return wall_age > cfg.camera_stale_backstop_s, (
                f"no frame for {wall_age:.2f} s of wall time (backstop {cfg.camera_stale_backstop_s} s)"
            )
        if cfg.camera_stale_clock == "sim":
            if wall_age > cfg.camera_stale_backstop_s:
                return (
                    True,
                    f"no frame for {wall_age:.2f} s of wall time (backstop {cfg.camera_stale_backstop_s} s)",
                )
            f = self._frame
            if f is not None:
                sim_age = self.now() - f.stamp_s
                return sim_age > cfg.camera_stale_s, (
                    f"no frame for {sim_age:.2f} s of sim time (limit {cfg.camera_stale_s} s)"
                )
        return wall_age > cfg.camera_stale_s, (
            f"no frame for {wall_age:.2f} s (limit {cfg.camera_stale_s} s)"
        )

    async def run(self, main: Callable[[FlightRuntime], Awaitable[T]]) -> T:
        """Run ``main(self)`` with the stream and the watchdog beside it."""
        result: list[T] = []
        pump: asyncio.Task[None] | None = None
        previous_clock = getattr(self.autopilot, "clock", None)
        if self.frames is not None:
            self.autopilot.clock = self.frames  # type: ignore[attr-defined]

        async def body() -> None:
            try:
                result.append(await main(self))
            finally:
                if self.frames is not None:
                    self.frames.leave()
                    self.autopilot.clock = previous_clock  # type: ignore[attr-defined]
                self._stopping = True
                stream.cancel()
                dog.cancel()
                if pump is not None:
                    pump.cancel()

        try:
            async with TaskGroup() as tg:
                stream = tg.create_task(self._setpoint_stream(), name="setpoint-stream")
                dog = tg.create_task(self._watchdog(), name="watchdog")
                if self.camera is not None:
                    pump = tg.create_task(self._camera_pump(), name="camera-pump")
                mission = tg.create_task(body(), name="mission")
                if self.frames is not None:
                    self.frames.join(mission)  # before the pump's first frame
        except BaseExceptionGroup as group:
            # Surface the first real error (LinkLost from the watchdog, or the mission's own).
            raise first_error(group) from None
        return result[0]

    def _event(self, message: str) -> None:
        if self.log is not None:
            self.log.event(message)
        log.info("%s", message)


def first_error(group: BaseExceptionGroup) -> BaseException:
    """The first exception in a TaskGroup's group (nested groups searched depth first)
    that is not a cancellation: the cause a runtime re-raises; the group if none."""
    for exc in group.exceptions:
        if isinstance(exc, BaseExceptionGroup):
            return first_error(exc)
        if not isinstance(exc, asyncio.CancelledError):
            return exc
    return group


class _Consumer:
    def __init__(self, rt: FlightRuntime) -> None:
        self.rt = rt

    def __enter__(self) -> _Consumer:
        self.rt._consumers += 1
        return self

    def __exit__(self, *exc: object) -> None:
        self.rt._consumers -= 1
        self.rt._ack_pacer.reset()
