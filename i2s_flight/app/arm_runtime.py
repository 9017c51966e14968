"""The arm's runtime: the runtime core (:mod:`i2s_flight.app.runtime_core`) with the arm as
its robot: ``govern_twist`` -> one twist on the arm agent's Zenoh link.

Tasks:

1. Twist stream: at a fixed rate (30 Hz, wall) it publishes the twist governor's output
   (:func:`~i2s_flight.safety.govern_twist`) for the newest command, or the zero twist
   (hold) when no fresh command exists, when the wrist camera or the state is stale, or
   after a fault. A new command is also published at once (through the same governor),
   so that in lockstep the simulator steps with the twist computed from the frame it
   last sent. It is the only path to the agent's twist input.
2. Watchdog: wrist camera stale (> 0.5 s; in lockstep 0.5 s of sim time, with a 10 s wall
   backstop, as the drone's) or state stale -> hold and a fault; no state for
   ``link_lost_s`` -> nothing more is sent and :class:`~i2s_flight.app.runtime.LinkLost` ends
   the run.
3. The wrist camera pump: the newest frame for the skill; in lockstep each frame is
   acknowledged (``{"index": n}``) by the skill that handled it (``frame_done``), or by
   the pump when no skill consumes frames, so the simulator never waits for nobody.
4. The mission, as a coroutine handed to :meth:`ArmRuntime.run`.

Time: :meth:`now` is the agent's clock from its state (sim time in lockstep, extrapolated
on the wall between states in realtime); liveness is measured on the wall clock.
"""

from __future__ import annotations

import asyncio
import logging
import math
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass
from typing import Any

import numpy as np

from i2s_flight.app.flightlog import FlightLog
from i2s_flight.app.runtime_core import RuntimeCore, StreamConfig
from i2s_flight.camera.base import Camera
from i2s_flight.command_source import CommandSource
from i2s_flight.robot.arm_link import ArmLink
from i2s_flight.robot.frame_feed import FrameFeed
from i2s_flight.safety import TwistLimits, govern_twist
from i2s_flight.servo.dof import DofSpec
from i2s_flight.types import Frame, Twist

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ArmRuntimeConfig(StreamConfig):
    """The core's settings (``camera_stale_clock``: the same rule as the drone's) and the
    arm's."""

    twist_rate_hz: float = 30.0
    state_stale_s: float = 0.5
    link_lost_s: float = 2.0
    first_frame_s: float = 3.0  # engage() waits this long for the first wrist frame

    def __post_init__(self) -> None:
        self._check("twist_rate_hz", 100.0, ("state_stale_s", "link_lost_s", "first_frame_s"))

    @classmethod
    def lockstep(cls) -> ArmRuntimeConfig:
        """In lockstep the simulator pauses for the core: the camera's age is judged on
        the sim clock; a live agent states at least once a second (its ack timeout)."""
        return cls(camera_stale_clock="sim", state_stale_s=2.0, link_lost_s=3.0)


class ArmRuntime(RuntimeCore[tuple[Twist, str]]):
    """The arm's :class:`~mission_skills.skill.RobotRuntime` (and ``ArmSurface``).

    ``link``: the agent's Zenoh link (opened here if it is not); ``wrist``: the eye camera,
    started; ``overhead``: an optional second camera whose latest fresh frame goes with
    every foresight observation; ``first_frame_index``: frames below it belong to an
    earlier episode and are ignored.
    """

    stream_name = "twist-stream"
    camera_what = camera_name = "wrist frame"

    def __init__(
        self,
        link: ArmLink,
        wrist: Camera,
        limits: TwistLimits,
        *,
        overhead: Camera | None = None,
        flightlog: FlightLog | None = None,
        config: ArmRuntimeConfig | None = None,
        lockstep: bool = False,
        first_frame_index: int = 0,
        wall: Callable[[], float] = time.monotonic,
    ) -> None:
        self.link = link.open()
        self.overhead = overhead
        self.limits = limits
        self.config: ArmRuntimeConfig = config or (
            ArmRuntimeConfig.lockstep() if lockstep else ArmRuntimeConfig()
        )
        self._init_core(wrist, flightlog, self.config.twist_rate_hz, wall)
        self.camera: Camera = wrist
        self.lockstep = lockstep
        self._last_sent: Twist | None = None
        self._last_sent_t = -math.inf
        # The slew reference: the last twist sent at an earlier robot time. Twists sent at
        # the same robot time (lockstep: the sim waits) replace each other; the agent
        # applies the last one for its next tick, so that is what must change slowly,
        # by at most one tick's worth (``tick_s``, measured from the state's clock).
        self._ref: Twist | None = None
        self._ref_t = -math.inf
        self._seq = 0
        self._engaged = False
        self._now = 0.0  # now() never goes back
        self.state_fault = False
        self.last_reasons: tuple[str, ...] = ()
        self.feed = FrameFeed(wrist, self.frame_done, first_frame_index)
        self.kicks = 0
        self._state_t = -math.inf
        self.tick_s = math.inf

    # --- time -----------------------------------------------------------------------------
    def now(self) -> float:
        """The agent's clock (its latest state); 0 until a state arrives (its clock starts at
        0; the wall clock is never mixed in: ``now()`` only ever goes forward)."""
        st = self.link.state()
        if st is not None and st.t_s > self._state_t:
            if self._state_t > -math.inf:  # the agent's tick: its smallest clock step seen
                self.tick_s = min(self.tick_s, st.t_s - self._state_t)
            self._state_t = st.t_s
        if st is None:
            t = 0.0
        elif self.lockstep:
            t = st.t_s  # the simulator stands still while it waits for the core
        else:
            t = st.t_s + max(0.0, self._wall() - self.link.state_wall_s())
        self._now = max(self._now, t)
        return self._now

    def _sim_now(self) -> float | None:
        return None if self.link.state() is None else self.now()

    async def sleep(self, duration_s: float, poll_s: float = 0.02) -> None:
        end = self.now() + duration_s
        while self.now() < end:
            self.check()
            await asyncio.sleep(poll_s)

    @property
    def frame_clocked(self) -> bool:
        return False  # the arm agent's lockstep paces by acks; it has no frame clock

    # --- commands -------------------------------------------------------------------------
    @property
    def engaged(self) -> bool:
        return self._engaged

    async def engage(self) -> None:
        """Start the twist stream (with a hold), once the wrist camera delivers: commands
        are only ever computed from fresh frames. CameraTimeout if none comes within
        ``first_frame_s`` (a fresh subscription takes a moment to be routed)."""
        if not self._engaged:
            await self.next_frame(-1, timeout_s=self.config.first_frame_s)
            self._engaged = True
            self.hold(CommandSource.ENGAGE)
            self._event("twist stream started")

    def command_twist(self, twist: Twist, source: str) -> None:
        """The newest desired camera twist; governed and published now and by the stream."""
        if twist.frame != "camera":
            raise ValueError(
                f"ArmRuntime.command_twist: expected a camera twist, got {twist.frame!r}"
            )
        if not np.all(np.isfinite(twist.as_vector())):
            raise ValueError(f"ArmRuntime.command_twist: non-finite twist {twist}")
        self._set_command((twist, source))
        self._publish()

    def hold(self, source: str = CommandSource.HOLD) -> None:
        self.command_twist(Twist.zero("camera"), source)

    async def _send_one(self, dt_s: float) -> None:
        self._publish()  # the agent's tick, not the stream's, is the slew's step

    def _publish(self) -> None:
        """Govern the newest command and publish it (the stream and new commands)."""
        if not self._engaged or self.link_lost:
            return
        cmd = self._fresh_command()
        twist, source = cmd if cmd is not None else (Twist.zero(), "no_fresh_command")
        stale = self.camera_fault or self.state_fault or self.camera_stale()[0]
        stale = stale or self.link.state_age_s() > self.config.state_stale_s
        if self._held_for_staleness(source, stale):
            twist, source = Twist.zero(), CommandSource.STALE
        now = self.now()
        if now > self._last_sent_t:
            self._ref, self._ref_t = self._last_sent, self._last_sent_t
        # The agent applies one twist per tick: the change allowed is per tick at most,
        # however long ago the reference was sent (lockstep: whatever the wall timing).
        dt = min(now - self._ref_t, self.tick_s)
        sent, reasons = govern_twist(twist, self._ref, dt, self.limits)
        self.link.publish_twist(sent, self._seq, now)
        self._seq += 1
        self._last_sent, self._last_sent_t, self.last_reasons = sent, now, reasons
        self.stream.count(bool(reasons), cmd is not None)
        if self.log is not None:
            self.log.write(
                "setpoint",
                t_s=now,
                requested={"v_cam_m_s": twist.v_m_s, "w_cam_rad_s": twist.w_rad_s},
                sent={"v_cam_m_s": sent.v_m_s, "w_cam_rad_s": sent.w_rad_s},
                reasons=list(reasons),
                clipped=bool(reasons),
                source=str(source),
                seq=self._seq - 1,
                dt_s=dt,
            )

    # --- what a controller needs ----------------------------------------------------------
    def servo_dof(self) -> DofSpec:
        return DofSpec.camera6()

    def servo_attitude(self) -> np.ndarray | None:
        return None  # a 6-DoF solve needs no attitude

    def camera_pose(self) -> np.ndarray | None:
        return None  # the wrist camera's pose is the agent's; the servo works without it

    def servo_velocity(self) -> np.ndarray | None:
        return None  # the arm takes a camera twist at once (no carrier lag to model)

    def aux_frames(self) -> tuple[Frame, ...]:
        cam = self.overhead
        cfg = self.config
        limit_s = (
            cfg.camera_stale_backstop_s if cfg.camera_stale_clock == "sim" else cfg.camera_stale_s
        )
        if cam is None or cam.is_stale(limit_s):
            return ()
        frame = cam.latest_nowait()
        return () if frame is None else (frame,)

    # --- the arm's extras (ArmSurface) ----------------------------------------------------
    def pose_base_cam(self) -> np.ndarray | None:
        st = self.link.state()
        return None if st is None else st.T_base_cam.copy()

    async def set_gripper(self, closed: bool, timeout_s: float = 3.0) -> bool:
        self.link.publish_gripper(closed)
        self._event(f"gripper {'close' if closed else 'open'} sent")
        deadline = self._wall() + timeout_s
        while self._wall() < deadline:
            self.check()
            st = self.link.state()
            if st is not None and st.gripper_closed == closed:
                return True
            await asyncio.sleep(0.02)
        return False

    # --- frames ---------------------------------------------------------------------------
    async def next_frame(self, after_index: int = -1, timeout_s: float | None = None) -> Frame:
        """The newest wrist frame with an index above ``after_index`` (latest-frame
        semantics); CameraTimeout after ``timeout_s`` (default: the stale limit)."""
        cfg = self.config
        if timeout_s is None:  # on the sim clock the wall wait is a backstop: a fault ends it
            sim = cfg.camera_stale_clock == "sim"
            timeout_s = cfg.camera_stale_backstop_s if sim else cfg.camera_stale_s
        return await self.feed.next(after_index, timeout_s)

    @property
    def latest_frame(self) -> Frame | None:
        return self.feed.latest

    def frame_done(self, frame: Frame) -> None:
        if self.lockstep and not self.link_lost:
            self.link.ack(frame.index)

    def consume_frames(self) -> AbstractContextManager[Any]:
        return self.feed.consume()

    # --- faults, aborts, the end ----------------------------------------------------------
    async def safe_end(self) -> str:
        """Stop: the zero twist at once, kept up for a few frames so the agent applies it."""
        if self.link_lost:
            return "link lost: nothing sent"
        self.clear_abort()
        self.hold(CommandSource.SAFE_END)
        await self.feed.later(2, timeout_s=0.5)
        self.hold(CommandSource.SAFE_END)
        return "stopped"

    async def outcome(self) -> dict[str, Any] | None:
        """The judge after the arm has settled: the verdict two wrist frames after the call
        (the agent publishes the judge before the frame of the same tick)."""
        if self.link.judge() is None:
            return None
        await self.feed.later(2, timeout_s=1.0)
        judge = self.link.judge()
        return None if judge is None else dict(judge)

    # --- the core's hooks ----------------------------------------------------------------
    def _kick(self) -> None:
        """Lockstep, at the start: acknowledge the newest frame the agent announced (its
        state's ``frame_index``). The simulator waits for that ack; the frame itself may
        have gone out before this runtime's camera subscribed. (Never later: a frame that
        is merely slow must not be acknowledged unseen, or the sim steps on without its
        twist; a lost one costs the agent's own 1 s lockstep timeout.)"""
        st = self.link.state()
        if not self.lockstep or self.link_lost or st is None or st.frame_index < 0:
            return
        frame = self.feed.latest
        newest = max(st.frame_index, frame.index if frame is not None else -1)
        self.link.ack(newest)
        self.kicks += 1

    def _before_run(self) -> None:
        self._kick()

    def _pump(self) -> Any:
        return self.feed.pump(lambda: self._stopping, self.fault, self._event)

    def _mission_ending(self) -> None:
        if not self.link_lost:
            self.hold(CommandSource.HOLD)  # the last word is a stop

    async def _watch(self) -> None:
        if not self._engaged:
            return
        cfg = self.config
        state_age = self.link.state_age_s()
        self._check_link(state_age, cfg.link_lost_s, "arm state")
        await self._watch_camera()
        self.state_fault = self._flag(
            self.state_fault,
            state_age > cfg.state_stale_s,
            f"no arm state for {state_age:.2f} s (limit {cfg.state_stale_s} s)",
            CommandSource.STATE_STALE,
            "arm state",
        )
        await self.feed.block(self.camera_fault)  # no frame handed out while stale

    def _log_telemetry(self, flightlog: FlightLog) -> None:
        st = self.link.state()
        if st is None:
            return
        flightlog.write(
            "telemetry",
            t_s=st.t_s,
            T_base_cam=st.T_base_cam,
            gripper_closed=st.gripper_closed,
            stopped=st.stopped,
            safety=st.raw.get("safety", []),
        )
