"""The SITL loop: physics, flight modes, MAVLink, camera and judge, one tick at a time.

One tick (``1 / rate_hz`` of sim time):
1. MAVLink: read what arrived, answer, send due telemetry.
2. Commander: flight-mode logic -> control target.
3. Vehicle: cascaded controller + rigid-body physics.
4. World: collision check; judge: crossed / collision / out of bounds / timeout.
5. Camera (at its own rate): render, publish, and in lockstep wait for the ack.
6. Pacing: real time times ``speed``, or none in lockstep.

Deterministic lockstep (``SimConfig.deterministic``): every frame, from the first, waits
for its acknowledgement (a long wall-clock backstop, no fall-back to real time), and the
vehicle's state at the frame goes out on MAVLink just before the frame
(:meth:`~sitl.mavlink_px4.MavlinkEndpoint.sync`). While it waits, that state and the
frame itself are sent again every ``RESEND_S`` of wall time, so a client that connects
late (or is busy imagining) still finds both. Sim time then moves only when the
controller acknowledges: the same seed flies the same flight on any machine.
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pybullet as pb

from i2s_flight.frames import matrix_to_quat
from i2s_flight.link import keys
from i2s_flight.link.config import ZenohSettings, open_session
from i2s_flight.types import Frame, Pose
from sitl.camera import CameraRenderer, CameraSpec, T_ned_cam
from sitl.clock import LockstepGate, RealtimePacer
from sitl.commander import Commander
from sitl.estimator import EstimatorError, EstimatorNoise
from sitl.judge import EpisodeResult, Judge, Outcome
from sitl.mavlink_px4 import MavlinkEndpoint, MavlinkPorts
from sitl.params import ParamStore
from sitl.realism import Realism
from sitl.vehicle import ControlTarget, QuadParams, Quadrotor, VehicleState
from sitl.world import World, build_world

log = logging.getLogger(__name__)

#: Deterministic lockstep: how often (wall s) a waiting frame and its state are re-sent.
RESEND_S = 0.5


@dataclass
class SimConfig:
    world: str = "door"
    seed: int = 0
    autopilot: str = "px4"  # or "ardupilot"
    instance: int = 0  # PX4 SITL instance: every MAVLink port is offset by it
    lockstep: bool = False
    speed: float = 1.0
    lockstep_timeout_s: float = 1.0
    camera: CameraSpec | None = field(default_factory=CameraSpec)
    zenoh_endpoint: str | None = "tcp/127.0.0.1:7447"  # None: no Zenoh (MAVLink only)
    vehicle_name: str = "uav0"
    crash_on_collision: bool = True
    episode_timeout_s: float = 600.0
    record_path: Path | None = None  # judge JSON record
    clock_rate_hz: float = 50.0
    gui: bool = False  # PyBullet GUI window (needs a display)
    # Deterministic lockstep (implies lockstep): sim time moves only on acknowledgements;
    # a frame left unacknowledged this long (wall s) is stepped past, with a warning.
    deterministic: bool = False
    deterministic_backstop_s: float = 120.0
    # Privileged outputs on Zenoh: the true camera pose in every frame (and its depth),
    # the render queryable, the world description and the true state. False: a camera
    # and MAVLink only, as a real vehicle gives (for learned foresights; the oracle
    # then has nothing to render with).
    privileged: bool = True
    # Strict by default: a pre-arm phase, PX4's moving home (sitl/realism.py), as the real
    # autopilots did (issue 16). ``ideal``: none of it, for tests that need an exact vehicle.
    ideal: bool = False
    prearm_s: float | None = None  # None: drawn from the seed for the dialect
    # The autopilot's estimate vs the truth (sitl/estimator.py); None: the strict defaults
    # (sitl/realism.ESTIMATOR_DEFAULTS), or none with ``ideal``. Drawn from ``seed``.
    estimator: EstimatorNoise | None = None

    def __post_init__(self) -> None:
        if self.autopilot not in ("px4", "ardupilot"):
            raise ValueError(
                f"SimConfig.autopilot: expected px4 or ardupilot, got {self.autopilot!r}"
            )
        if not self.speed > 0:
            raise ValueError(f"SimConfig.speed: must be > 0, got {self.speed}")
        if not 0 <= self.instance < 1000:  # MavlinkPorts.for_instance's range
            raise ValueError(f"SimConfig.instance: expected 0..999, got {self.instance}")
        if self.deterministic:
            if self.camera is None or not self.zenoh_endpoint:
                raise ValueError(
                    "SimConfig.deterministic: needs the camera on Zenoh (its frames are the "
                    "clock), got camera="
                    f"{'None' if self.camera is None else 'set'} zenoh_endpoint={self.zenoh_endpoint!r}"
                )
            if not self.deterministic_backstop_s > 0:
                raise ValueError(
                    f"SimConfig.deterministic_backstop_s: must be > 0, got {self.deterministic_backstop_s}"
                )
            self.lockstep = True


class Simulator:
    """A PX4-looking (or ArduPilot-looking) vehicle in a PyBullet world."""

    def __init__(self, config: SimConfig | None = None) -> None:
        self.config = cfg = config or SimConfig()
        self.client_id = pb.connect(pb.GUI if cfg.gui else pb.DIRECT)
        self._closed = False
        try:
            self.world: World = build_world(cfg.world, cfg.seed, self.client_id)
            self.vehicle = Quadrotor(
                QuadParams(),
                VehicleState.at_rest(
                    np.asarray(self.world.spawn_p_ned_m, dtype=float), self.world.spawn_yaw_rad
                ),
            )
            self.params = ParamStore(cfg.autopilot)
            realism = Realism.for_sim(
                cfg.autopilot,
                cfg.seed,
                ideal=cfg.ideal,
                prearm_s=cfg.prearm_s,
                estimator=cfg.estimator,
            )
            # What the autopilot believes: MAVLink reports it and the flight modes fly on it;
            # the judge, the camera and the privileged outputs keep the truth.
            self.estimator = EstimatorError(realism.estimator, cfg.seed, self.vehicle.dt_s)
            self.commander = Commander(
                self.params,
                np.asarray(self.world.spawn_p_ned_m, dtype=float),
                self.world.spawn_yaw_rad,
                cfg.autopilot,
                realism,
            )
            self.ports = MavlinkPorts.for_instance(cfg.instance)
            self.endpoint = MavlinkEndpoint(self.commander, self.params, self.ports, cfg.autopilot)
            self.judge = Judge(self.world, timeout_s=cfg.episode_timeout_s)
            self.renderer = CameraRenderer(self.world, cfg.camera) if cfg.camera else None
            self.gate = (
                LockstepGate(cfg.deterministic_backstop_s, strict=True)
                if cfg.deterministic
                else LockstepGate(cfg.lockstep_timeout_s)
            )
            self.pacer = RealtimePacer(cfg.speed)
            self._zenoh: Any = None
            self._zenoh_parts: list[Any] = []
            if cfg.zenoh_endpoint:
                self._open_zenoh(cfg.zenoh_endpoint)
        except BaseException:
            self._disconnect()
            raise
        self.t_s = 0.0
        self.frame_index = -1
        self.ticks = 0
        self.frames_rendered = 0
        self.render_time_s = 0.0
        self._next_frame_t = 0.0
        self._next_clock_t = 0.0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()
        self.error: BaseException | None = None
        # Frames are still rendered but not published while set: a camera that stops with
        # MAVLink alive (the camera-fault tests).
        self.camera_paused = False

    # --- Zenoh -----------------------------------------------------------------
    def _open_zenoh(self, endpoint: str) -> None:
        from sitl.camera_service import CameraPublisher, RenderQueryable

        cfg = self.config
        self._zenoh = open_session(ZenohSettings.server(endpoint))
        v = cfg.vehicle_name
        self._clock_pub = self._zenoh.declare_publisher(keys.clock(v))
        self._judge_pub = self._zenoh.declare_publisher(keys.judge(v))
        self._cam_pub = CameraPublisher(self._zenoh, v, cfg.camera) if cfg.camera else None
        if not cfg.privileged:
            self._state_pub = None
            self._open_ack(v)
            return
        self._state_pub = self._zenoh.declare_publisher(keys.state_true(v))
        if self.renderer is not None:
            self._zenoh_parts.append(
                RenderQueryable(self._zenoh, v, self.renderer, clock=lambda: self.t_s)
            )

        world_json = json.dumps(self.world.to_json()).encode()
        self._zenoh_parts.append(
            self._zenoh.declare_queryable(
                keys.world_info(v), lambda q: q.reply(q.key_expr, world_json)
            )
        )
        self._open_ack(v)

    def _open_ack(self, v: str) -> None:
        def on_ack(sample: Any) -> None:
            try:
                self.gate.ack(int(sample.payload.to_bytes().decode("ascii")))
            except (ValueError, UnicodeDecodeError):
                log.warning(
                    "lockstep ack: not an integer frame index: %r", sample.payload.to_bytes()[:32]
                )

        self._zenoh_parts.append(self._zenoh.declare_subscriber(keys.lockstep_ack(v), on_ack))

    # --- one tick -------------------------------------------------------------
    def step(self) -> None:
        cfg = self.config
        dt_s = self.vehicle.dt_s
        prev_p = self.vehicle.state.p_ned_m.copy()
        believed = self.reported_state
        self.endpoint.service(self.t_s, time.monotonic(), believed)
        target: ControlTarget = self.commander.update(self.t_s, believed)
        self.vehicle.step(self.estimator.to_truth(target))
        self.estimator.step()
        self.t_s += dt_s
        self.ticks += 1
        st = self.vehicle.state
        collision = None
        if not st.on_ground or np.linalg.norm(st.v_ned_m_s) > 0.05:
            collision = self.world.vehicle_collision(st.p_ned_m, st.q_ned_frd)
        if collision and cfg.crash_on_collision and not st.crashed:
            self.vehicle.crash()
            self.commander.notify_crash(self.t_s, collision)
        if self.judge.result is None and self.judge.update(self.t_s, prev_p, st.p_ned_m, collision):
            self._publish_judge(self.judge.result)
        if self._zenoh is not None and self.t_s >= self._next_clock_t:
            self._next_clock_t += 1.0 / cfg.clock_rate_hz
            self._clock_pub.put(json.dumps({"t_s": self.t_s}).encode())
        if self.renderer is not None and self.t_s >= self._next_frame_t:
            self._next_frame_t += 1.0 / self.renderer.spec.rate_hz
            self._camera_frame()

    def _camera_frame(self) -> Frame:
        assert self.renderer is not None
        st = self.vehicle.state
        T = T_ned_cam(st.p_ned_m, st.q_ned_frd, self.renderer.spec.mount)
        t0 = time.perf_counter()
        rgb, depth = self.renderer.render(T)
        self.render_time_s += time.perf_counter() - t0
        self.frames_rendered += 1
        self.frame_index += 1
        frame = Frame(
            rgb=rgb,
            stamp_s=self.t_s,
            intrinsics=self.renderer.spec.intrinsics,
            index=self.frame_index,
            pose_true=Pose(T[:3, 3], matrix_to_quat(T[:3, :3]), parent="ned", child="camera"),
            depth_m=depth,
        )
        if self._zenoh is not None and self._cam_pub is not None and not self.camera_paused:
            if self.config.deterministic:
                self.endpoint.sync(self.t_s, time.monotonic(), self.reported_state)
            self._publish_frame(frame, st)
            if self.config.lockstep and self.gate.attached:
                acked = self.gate.wait(self.frame_index, idle=self._idle_while_waiting(frame))
                if not acked and self.config.deterministic:
                    log.warning(
                        "deterministic lockstep: frame %d not acknowledged within %.0f s of "
                        "wall time; stepping on (this flight is no longer reproducible)",
                        self.frame_index,
                        self.gate.timeout_s,
                    )
                self.pacer.rebase(self.t_s)
        self.last_frame = frame
        return frame

    def _publish_frame(self, frame: Frame, st: VehicleState) -> None:
        assert self._cam_pub is not None
        if self._state_pub is None:  # not privileged: what a real camera gives
            frame = Frame(frame.rgb, frame.stamp_s, frame.intrinsics, frame.index)
            self._cam_pub.publish(frame)
            return
        self._cam_pub.publish(frame)
        self._state_pub.put(json.dumps(_state_json(st)).encode())

    def _idle_while_waiting(self, frame: Frame) -> Any:
        """What runs while a frame waits for its ack: MAVLink's wall-clock duties and, when
        deterministic, the frame and its state again every RESEND_S (the client may have
        subscribed after the first copy; it drops an index it has seen)."""
        last_resend = [time.monotonic()]

        def idle() -> None:
            now = time.monotonic()
            believed = self.reported_state
            self.endpoint.service(self.t_s, now, believed)
            if self.config.deterministic and now - last_resend[0] >= RESEND_S:
                last_resend[0] = now
                self.endpoint.resend_streams()
                self.endpoint.sync(self.t_s, now, believed)
                self._publish_frame(frame, self.vehicle.state)

        return idle

    def _publish_judge(self, result: EpisodeResult | None) -> None:
        if result is None:
            return
        log.info("judge: %s (%s) at t=%.2f s", result.outcome.value, result.detail, result.t_s)
        if self.config.record_path is not None:
            self.judge.write(self.config.record_path)
        if self._zenoh is not None:
            self._judge_pub.put(json.dumps(result.to_json()).encode())

    # --- running ----------------------------------------------------------------
    def run(self, duration_s: float | None = None) -> None:
        """Run in the calling thread until stopped (or for ``duration_s`` of sim time)."""
        end = None if duration_s is None else self.t_s + duration_s
        self.pacer.rebase(self.t_s)
        while not self._stop.is_set() and (end is None or self.t_s < end):
            self.step()
            if self.ticks % 4 == 0 and self._paced():
                self.pacer.pace(self.t_s)

    def _paced(self) -> bool:
        """Real-time pacing applies unless lockstep runs free: with an attached
        controller (it paces by its acks) or with no camera at all."""
        if not self.config.lockstep:
            return True
        return self.renderer is not None and not self.gate.attached

    def start(self) -> Simulator:
        """Run in a background thread; errors are kept in ``self.error``."""

        def target() -> None:
            try:
                self.run()
            except BaseException as e:  # surfaced to the owner through .error
                log.exception("simulator loop died")
                self.error = e

        self._thread = threading.Thread(target=target, name="sitl", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.close()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self.config.record_path is not None:
            self.judge.write(self.config.record_path)  # "running" if the episode never ended
        self.endpoint.close()
        for part in self._zenoh_parts:
            try:
                part.close() if hasattr(part, "close") else part.undeclare()
            except Exception:  # closing a half-dead session must not mask the real error
                log.debug("zenoh close failed", exc_info=True)
        if self._zenoh is not None:
            self._zenoh.close()
        self._disconnect()

    def _disconnect(self) -> None:
        with contextlib.suppress(pb.error):
            pb.disconnect(physicsClientId=self.client_id)

    def __enter__(self) -> Simulator:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    @property
    def reported_state(self) -> VehicleState:
        """The autopilot's estimate of the vehicle (the truth itself with no estimator)."""
        return self.estimator.estimate(self.vehicle.state)

    @property
    def outcome(self) -> Outcome:
        return self.judge.result.outcome if self.judge.result else Outcome.RUNNING


def _state_json(st: VehicleState) -> dict[str, Any]:
    return {
        "t_s": st.t_s,
        "p_ned_m": st.p_ned_m.tolist(),
        "v_ned_m_s": st.v_ned_m_s.tolist(),
        "q_ned_frd": st.q_ned_frd.tolist(),
        "w_frd_rad_s": st.w_frd_rad_s.tolist(),
        "on_ground": st.on_ground,
        "crashed": st.crashed,
    }
