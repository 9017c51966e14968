"""The arm agent: an :class:`~manipulation.arm.Arm` on Zenoh (docs/manipulation.md).

One tick (``1 / rate_hz`` of agent time):

1. Serve what the Zenoh threads queued for the arm (render, world, reset queries).
2. Command: the latest valid twist through the agent's safety layer
   (:func:`~manipulation.agent_safety.govern_twist`), then ``arm.apply_cam_twist`` for one
   tick; the transition to "stopped" also calls ``arm.stop()`` and is logged. A pending
   gripper command is applied.
3. Observe and publish: state JSON, judge JSON (sim), the overhead frame (every
   ``overhead_every`` ticks) and the wrist frame, last: frame ``n`` closes tick ``n``.
   Frames carry the agent's index and clock, which only ever increase (across resets too).
4. Wait: in lockstep (sim only), for the core's ack of wrist frame ``n``, at most
   ``lockstep_timeout_s`` (wall), serving queries meanwhile; while no core acks (none
   attached yet, or it left) and in realtime, pace to the wall clock.

The agent's clock is ticks x ``1 / rate_hz``; the arm's own clock (``ArmState.t_s``) is
reported beside it as ``arm_t_s``.
"""

from __future__ import annotations

import dataclasses
import logging
import statistics
import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from i2s_flight.link import keys
from i2s_flight.link.codec import encode_json
from i2s_flight.link.config import ZenohSettings, open_session
from manipulation.agent_link import (
    FramePublisher,
    LatestTwist,
    LoopTasks,
    RejectLog,
    inbox_subscriber,
    parse_ack,
    parse_gripper,
    twist_subscriber,
)
from manipulation.agent_queries import SimulatedArm, declare_sim_queryables
from manipulation.agent_safety import (
    NO_COMMAND,
    AgentLimits,
    GovernedTwist,
    camera_twist,
    govern_twist,
)
from manipulation.arm import CAMERA_NAMES, Arm, ArmError, ArmState
from manipulation.poses import T_to_list
from sitl.clock import LockstepGate

log = logging.getLogger("manipulation.agent")

CLOCKS = ("lockstep", "realtime")
#: Where an agent listens by default (the SITL drone takes 7447, the foresight service 7450).
DEFAULT_AGENT_ENDPOINT = "tcp/127.0.0.1:7460"


class ArmAgent:
    """Runs ``arm`` on Zenoh: frames, state and judge out; twists, gripper and acks in."""

    def __init__(
        self,
        arm: Arm,
        *,
        robot: str = "xarm",
        zenoh: ZenohSettings | None = None,
        clock: str = "lockstep",
        rate_hz: float = 30.0,
        limits: AgentLimits | None = None,
        cameras: Sequence[str] = CAMERA_NAMES,
        overhead_every: int = 1,
        lockstep_timeout_s: float = 1.0,
        query_timeout_s: float = 5.0,
        status_every_s: float = 5.0,
        privileged: bool = True,
    ) -> None:
        keys.arm_state(robot)  # validates the name
        if clock not in CLOCKS:
            raise ValueError(f"ArmAgent.clock: expected one of {CLOCKS}, got {clock!r}")
        self.sim: SimulatedArm | None = arm if isinstance(arm, SimulatedArm) else None
        if clock == "lockstep" and self.sim is None:
            raise ValueError(
                f"ArmAgent.clock: lockstep needs a simulated arm; {arm.name!r} runs in realtime"
            )
        if not (np.isfinite(rate_hz) and 0 < rate_hz <= 1000):
            raise ValueError(f"ArmAgent.rate_hz: expected 0 < rate_hz <= 1000, got {rate_hz}")
        unknown = [c for c in cameras if c not in CAMERA_NAMES]
        if unknown or "wrist" not in cameras:
            raise ValueError(
                f"ArmAgent.cameras: need 'wrist' and names from {CAMERA_NAMES}, got {list(cameras)}"
            )
        if overhead_every < 1:
            raise ValueError(f"ArmAgent.overhead_every: expected >= 1, got {overhead_every}")
        self.arm = arm
        self.robot = robot
        self.settings = zenoh or ZenohSettings.server(DEFAULT_AGENT_ENDPOINT)
        self.clock = clock
        self.dt_s = 1.0 / rate_hz
        self.limits = limits or AgentLimits()
        self.cameras = tuple(c for c in CAMERA_NAMES if c in cameras)  # wrist published last
        self.overhead_every = overhead_every
        self.query_timeout_s = query_timeout_s
        self.status_every_s = status_every_s
        # False: a simulator serves no render at other poses and its frames carry no true
        # pose, as a real arm's (the world and reset queries stay: the core picks the
        # episode with them and logs the judge's goal; no foresight reads them).
        self.privileged = privileged
        self.gate = LockstepGate(lockstep_timeout_s)
        self.tasks = LoopTasks()
        self.latest = LatestTwist()
        self.rejects = RejectLog()
        self.t_s = 0.0  # the agent clock
        self.frame_index = -1
        self.ticks = 0
        self.error: BaseException | None = None
        self.arm_error = ""  # the last ArmError the arm raised, "" if none
        self._applied = GovernedTwist(np.zeros(6), (NO_COMMAND,))
        self._stopped = True
        self._state: ArmState = arm.state()
        self._gripper_lock = threading.Lock()
        self._gripper_request: bool | None = None
        self._tick_s: deque[float] = deque(maxlen=600)
        self._frame_walls: deque[float] = deque(maxlen=600)
        self._next_wall = 0.0
        self._command_wall_s = 0.0  # time.monotonic() of the last safety decision
        self.session: Any = None
        self._parts: list[Any] = []
        self._frames: dict[str, FramePublisher] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # --- Zenoh ---------------------------------------------------------------------------
    def open(self) -> ArmAgent:
        """Open the session and declare every key of the contract (idempotent)."""
        if self.session is not None:
            return self
        self.session = s = open_session(self.settings)
        r = self.robot
        block = self.clock == "lockstep"
        self._frames = {c: FramePublisher(s, r, c, block) for c in self.cameras}
        self._state_pub = s.declare_publisher(keys.arm_state(r))
        self._judge_pub = s.declare_publisher(keys.judge(r))
        self._parts = [*self._frames.values(), self._state_pub, self._judge_pub]
        inbox = {
            keys.twist_cmd(r): twist_subscriber(
                self.latest, self.rejects, keys.twist_cmd(r), lambda: self.t_s
            ),
            keys.gripper_cmd(r): self._on_gripper,
        }
        if self.clock == "lockstep":
            inbox[keys.lockstep_ack(r)] = self._on_ack
        self._parts.append(inbox_subscriber(s, keys.robot_all(r), inbox))
        if self.sim is not None:
            self._parts += declare_sim_queryables(self, self.sim, render=self.privileged)
        return self

    def _on_gripper(self, sample: Any) -> None:
        try:
            closed = parse_gripper(sample.payload.to_bytes())
        except Exception as e:
            self.rejects.reject("gripper", keys.gripper_cmd(self.robot), e)
            return
        with self._gripper_lock:
            self._gripper_request = closed

    def _on_ack(self, sample: Any) -> None:
        try:
            index = parse_ack(sample.payload.to_bytes())
        except Exception as e:
            self.rejects.reject("ack", keys.lockstep_ack(self.robot), e)
            return
        self.gate.ack(index)

    # --- one tick ------------------------------------------------------------------------
    def step(self) -> None:
        """Command, observe and publish (steps 1-3 of the module docstring)."""
        self.tasks.run_pending()
        t0 = time.perf_counter()
        self._command()
        self.t_s += self.dt_s
        self.ticks += 1
        self._observe()
        self._tick_s.append(time.perf_counter() - t0)
        self._frame_walls.append(time.monotonic())

    def _command(self) -> None:
        st = self._state
        got = self.latest.get()
        v_cam = None
        age_wall_s = age_clock_s = float("inf")
        if got is not None:
            cmd = got.command
            v_cam = camera_twist(cmd.frame, cmd.as_vector(), self.arm.T_tool_cam, st.T_base_cam)
            age_wall_s = time.monotonic() - got.received_wall_s
            age_clock_s = self.t_s - got.received_clock_s
        self._command_wall_s = time.monotonic()
        applied = govern_twist(
            v_cam,
            age_wall_s=age_wall_s,
            age_clock_s=age_clock_s,
            dt_s=self.dt_s,
            T_base_cam=st.T_base_cam,
            limits=self.limits,
        )
        if applied.stopped and not self._stopped:
            self._arm_call("stop", self.arm.stop)
            seq = got.command.seq if got is not None else None
            log.warning(
                "arm stopped: %s (last twist seq %s, %.3f s ago wall, %.3f s agent clock)",
                ",".join(applied.reasons) or "zero twist",
                seq,
                age_wall_s,
                age_clock_s,
            )
        elif not applied.stopped and self._stopped:
            log.info("arm moving: twist seq %s", got.command.seq if got else None)
        self._stopped = applied.stopped
        self._applied = applied
        self._arm_call("apply_cam_twist", self.arm.apply_cam_twist, applied.v_cam, self.dt_s)
        with self._gripper_lock:
            request, self._gripper_request = self._gripper_request, None
        if request is not None and self._arm_call("set_gripper", self.arm.set_gripper, request):
            log.info("gripper %s", "closed" if request else "open")

    def _arm_call(self, what: str, fn: Callable[..., Any], *args: Any) -> bool:
        """Call the arm; an ArmError (a refused command, a camera that went stale, an
        e-stop on hardware) is logged once per distinct message and reported in the state,
        and the agent goes on (it keeps publishing, so the core sees the arm is stuck)."""
        try:
            fn(*args)
        except ArmError as e:
            self._arm_failed(what, e)
            return False
        return True

    def _arm_failed(self, what: str, e: ArmError) -> None:
        message = f"{what}: {e}"
        if message != self.arm_error:
            log.error("arm refused %s", message)
        self.arm_error = message

    def _observe(self) -> None:
        self.frame_index += 1
        n = self.frame_index
        self._state = st = self.arm.state()
        self._state_pub.put(encode_json(self._state_json(st)))
        if self.sim is not None:
            self._judge_pub.put(encode_json(self.sim.judge()))
        for name in self.cameras:  # the wrist comes last
            if name != "wrist" and n % self.overhead_every:
                continue
            try:
                frame = self.arm.render(name)
            except ArmError as e:
                self._arm_failed(f"render {name}", e)
                continue
            frame = dataclasses.replace(frame, index=n, stamp_s=self.t_s)
            if not self.privileged:
                frame = dataclasses.replace(frame, pose_true=None)
            self._frames[name].publish(frame)

    def _state_json(self, st: ArmState) -> dict[str, Any]:
        got = self.latest.get()
        return {
            "t_s": self.t_s,
            "wall_s": time.monotonic(),
            "command_wall_s": self._command_wall_s,
            "frame_index": self.frame_index,
            "arm": self.arm.name,
            "arm_t_s": float(st.t_s),
            "q_rad": [float(v) for v in st.q_rad],
            "dq_rad_s": [float(v) for v in st.dq_rad_s],
            "T_base_tool": T_to_list(st.T_base_tool),
            "T_base_cam": T_to_list(st.T_base_cam),
            "gripper_closed": bool(st.gripper_closed),
            "in_collision": bool(st.in_collision),
            "contacts": list(st.contacts),
            "limited": list(st.limited),
            "safety": list(self._applied.reasons),
            "stopped": self._applied.stopped,
            "v_cam_applied": [float(v) for v in self._applied.v_cam],
            "cmd_seq": got.command.seq if got is not None else None,
            "rejected": self.rejects.snapshot(),
            "tick_ms": 1000.0 * self._tick_s[-1] if self._tick_s else None,
            "arm_error": self.arm_error,
        }

    def new_episode(self, world: dict[str, Any]) -> dict[str, Any]:
        """After a reset (loop thread): forget the old command and say where the new
        episode's frames start."""
        self.latest.clear()
        self._state = self.arm.state()
        return {**world, "first_frame_index": self.frame_index + 1, "t_s": self.t_s}

    # --- waiting -------------------------------------------------------------------------
    def _serve(self) -> None:
        self.tasks.run_pending()

    def _wait(self) -> None:
        if self.clock == "lockstep" and self.gate.attached:
            if not self.gate.wait(self.frame_index, idle=self._serve, idle_period_s=0.005):
                log.warning(
                    "lockstep: no ack of frame %d within %.1f s; going on",
                    self.frame_index,
                    self.gate.timeout_s,
                )
            self._next_wall = time.monotonic()
            return
        self._next_wall += self.dt_s
        now = time.monotonic()
        if now - self._next_wall > 0.25:  # far behind (a stall): drop the debt, do not race
            self._next_wall = now
        while (left := self._next_wall - time.monotonic()) > 0:
            self.tasks.run_pending(wait_s=left)

    # --- running -------------------------------------------------------------------------
    def run(self, max_ticks: int | None = None) -> None:
        """Run in the calling thread until :meth:`request_stop` (or ``max_ticks``)."""
        self.open()
        self._next_wall = time.monotonic()
        last_status = time.monotonic()
        try:
            self._observe()  # frame 0: the start, before any command
            while not self._stop.is_set() and (max_ticks is None or self.ticks < max_ticks):
                self._wait()
                self.step()
                if time.monotonic() - last_status >= self.status_every_s:
                    last_status = time.monotonic()
                    log.info("%s", self.status_line())
        finally:
            self.arm.stop()

    def status_line(self) -> str:
        s = self.stats()
        return (
            f"t={self.t_s:.1f} s frames={self.frame_index + 1} tick {s['tick_ms_median']:.1f} ms "
            f"median ({s['tick_ms_p95']:.1f} p95), {s['fps']:.1f} fps, safety="
            f"{','.join(self._applied.reasons) or 'ok'}, rejected={self.rejects.snapshot()}"
        )

    def stats(self) -> dict[str, float]:
        ticks = sorted(self._tick_s) or [0.0]
        walls = list(self._frame_walls)
        span = walls[-1] - walls[0] if len(walls) > 1 else 0.0
        return {
            "tick_ms_median": 1000.0 * statistics.median(ticks),
            "tick_ms_p95": 1000.0 * ticks[int(0.95 * (len(ticks) - 1))],
            "fps": (len(walls) - 1) / span if span > 0 else 0.0,
        }

    def start(self) -> ArmAgent:
        """Run in a background thread; an error ends the loop and is kept in ``error``."""
        self.open()

        def target() -> None:
            try:
                self.run()
            except BaseException as e:  # surfaced to the owner through .error
                log.exception("agent loop died")
                self.error = e

        self._thread = threading.Thread(target=target, name="arm-agent", daemon=True)
        self._thread.start()
        return self

    def request_stop(self) -> None:
        self._stop.set()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def close(self) -> None:
        """Stop the loop (the arm gets a zero velocity), undeclare, close the session."""
        self._stop.set()
        self.tasks.close()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        for part in self._parts:
            try:
                part.undeclare()
            except Exception:  # closing a half-dead session must not mask the real error
                log.debug("zenoh undeclare failed", exc_info=True)
        self._parts = []
        if self.session is not None:
            session, self.session = self.session, None
            session.close()

    def __enter__(self) -> ArmAgent:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
