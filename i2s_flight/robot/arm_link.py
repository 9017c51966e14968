"""The core's end of the arm agent's Zenoh contract (docs/manipulation.md).

In: the state JSON (``keys.arm_state``) and the judge JSON (``keys.judge``), decoded in
Zenoh's callback thread and kept as the latest value with its arrival time (wall clock).
A payload that does not decode is counted and logged, never raised into Zenoh.
Out: twists (``encode_twist``, camera frame), gripper commands, lockstep acks (JSON
``{"index": n}``). Queries (simulator only): ``reset`` and ``world``.

The wrist and overhead frames are not read here: they come through the ordinary camera
backend (:class:`~i2s_flight.camera.zenoh_stream.ZenohCamera`).
"""

from __future__ import annotations

import contextlib
import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from i2s_flight.foresight.oracle_reach import transform_from
from i2s_flight.link import keys
from i2s_flight.link.codec import PayloadError, decode_json, encode_json, encode_twist
from i2s_flight.types import Twist

log = logging.getLogger(__name__)


class AgentQueryError(RuntimeError):
    """The agent refused a query or did not answer it (the message says which and why)."""


@dataclass(frozen=True)
class ArmTelemetry:
    """The agent's state message, with what the core uses decoded. ``t_s``: the agent's
    clock (sim time in simulation); ``raw``: the whole JSON."""

    t_s: float
    T_base_cam: np.ndarray
    gripper_closed: bool
    stopped: bool
    frame_index: int
    raw: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> ArmTelemetry:
        t_s = obj.get("t_s")
        # An int of 400 digits is valid JSON but no float (isfinite would overflow): refused.
        if (
            isinstance(t_s, bool)
            or not isinstance(t_s, (int, float))
            or (isinstance(t_s, int) and abs(t_s) >= 2**1023)
            or not math.isfinite(t_s)
        ):
            raise PayloadError(f"state.t_s: expected a finite number, got {t_s!r}")
        try:
            T = transform_from(obj.get("T_base_cam"), "state.T_base_cam")
        except ValueError as e:
            raise PayloadError(str(e)) from None
        index = obj.get("frame_index", -1)
        return cls(
            t_s=float(t_s),
            T_base_cam=T,
            gripper_closed=bool(obj.get("gripper_closed", False)),
            stopped=bool(obj.get("stopped", False)),
            frame_index=int(index) if isinstance(index, int) else -1,
            raw=obj,
        )


class _Latest:
    """One value written by Zenoh's thread, read by the event loop, with its arrival time."""

    def __init__(self, wall: Callable[[], float]) -> None:
        self._wall = wall
        self._lock = threading.Lock()
        self.value: Any = None
        self.wall_s = -math.inf
        self.count = 0

    def put(self, value: Any) -> None:
        with self._lock:
            self.value, self.wall_s = value, self._wall()
            self.count += 1

    def get(self) -> tuple[Any, float]:
        with self._lock:
            return self.value, self.wall_s


class ArmLink:
    """The arm agent ``robot`` over an open Zenoh ``session`` (shared, left open).

    ``lockstep``: twists and acks block on a congested link instead of being dropped (the
    simulator waits for every ack, and the twist before it is the one it applies; Zenoh's
    default drops a message after 1 ms without room, which a loaded CPU reaches).
    """

    def __init__(
        self,
        session: Any,
        robot: str = "xarm",
        wall: Callable[[], float] = time.monotonic,
        lockstep: bool = False,
    ):
        self.session = session
        self.robot = robot
        self.lockstep = lockstep
        self._wall = wall
        self.state_key, self.judge_key = keys.arm_state(robot), keys.judge(robot)
        self._state = _Latest(wall)
        self._judge = _Latest(wall)
        self.decode_errors = 0
        self._parts: list[Any] = []
        self._twist_pub: Any = None
        self._gripper_pub: Any = None
        self._ack_pub: Any = None

    # --- lifecycle ------------------------------------------------------------------------
    def open(self) -> ArmLink:
        if self._parts:
            return self
        import zenoh

        s, r = self.session, self.robot
        cc = zenoh.CongestionControl.BLOCK if self.lockstep else zenoh.CongestionControl.DROP
        self._twist_pub = s.declare_publisher(
            keys.twist_cmd(r), express=True, congestion_control=cc
        )
        self._gripper_pub = s.declare_publisher(
            keys.gripper_cmd(r), congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._ack_pub = s.declare_publisher(
            keys.lockstep_ack(r), express=True, congestion_control=zenoh.CongestionControl.BLOCK
        )
        self._parts = [
            self._twist_pub,
            self._gripper_pub,
            self._ack_pub,
            s.declare_subscriber(self.state_key, self._on_state),
            s.declare_subscriber(self.judge_key, self._on_judge),
        ]
        return self

    def close(self) -> None:
        for part in self._parts:
            with contextlib.suppress(Exception):  # a dead session must not mask the cause
                part.undeclare()
        self._parts = []

    def __enter__(self) -> ArmLink:
        return self.open()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # --- in (Zenoh's thread) --------------------------------------------------------------
    def _decode(self, key: str, sample: Any) -> dict[str, Any] | None:
        try:
            obj = decode_json(sample.payload.to_bytes(), expect=dict)
        except Exception as e:  # never let anything escape into Zenoh's thread
            self._reject(key, e)
            return None
        return dict(obj)

    def _reject(self, key: str, e: Exception) -> None:
        self.decode_errors += 1
        if self.decode_errors <= 5 or self.decode_errors % 100 == 0:
            log.error("arm link: bad payload #%d on %s: %s", self.decode_errors, key, e)

    def _on_state(self, sample: Any) -> None:
        obj = self._decode(self.state_key, sample)
        if obj is None:
            return
        try:
            self._state.put(ArmTelemetry.from_json(obj))
        except Exception as e:
            self._reject(self.state_key, e)

    def _on_judge(self, sample: Any) -> None:
        obj = self._decode(self.judge_key, sample)
        if obj is not None:
            self._judge.put(obj)

    # --- the latest values ----------------------------------------------------------------
    def state(self) -> ArmTelemetry | None:
        value, _ = self._state.get()
        return value  # type: ignore[no-any-return]

    def state_age_s(self) -> float:
        return self._wall() - self._state.get()[1]

    def state_wall_s(self) -> float:
        return self._state.get()[1]

    def judge(self) -> dict[str, Any] | None:
        value, _ = self._judge.get()
        return value  # type: ignore[no-any-return]

    @property
    def states_received(self) -> int:
        return self._state.count

    # --- out ------------------------------------------------------------------------------
    def publish_twist(self, twist: Twist, seq: int, stamp_s: float) -> None:
        if twist.frame != "camera":
            raise ValueError(f"ArmLink.publish_twist: expected a camera twist, got {twist.frame!r}")
        self._twist_pub.put(encode_twist(twist.v_m_s, twist.w_rad_s, seq=seq, stamp_s=stamp_s))

    def publish_gripper(self, closed: bool) -> None:
        self._gripper_pub.put(encode_json({"closed": bool(closed)}))

    def ack(self, index: int) -> None:
        self._ack_pub.put(encode_json({"index": int(index)}))

    # --- queries (simulator) --------------------------------------------------------------
    def query(self, key: str, payload: bytes | None, timeout_s: float) -> dict[str, Any] | None:
        """The JSON reply of the queryable ``key``; None if nobody answers in ``timeout_s``
        (routes are still being learnt right after a session opens: asked again until then);
        AgentQueryError if the agent refuses."""
        deadline = time.monotonic() + timeout_s
        while True:
            left = max(deadline - time.monotonic(), 0.01)
            for reply in self.session.get(key, payload=payload, timeout=left):
                if reply.ok is None:
                    raise AgentQueryError(f"{key}: refused: {reply.err.payload.to_string()}")
                try:
                    return dict(decode_json(reply.ok.payload.to_bytes(), expect=dict))
                except PayloadError as e:
                    raise AgentQueryError(f"{key}: bad reply: {e}") from None
            if time.monotonic() + 0.05 >= deadline:
                return None
            time.sleep(0.05)

    def world(self, timeout_s: float = 3.0) -> dict[str, Any] | None:
        """The simulated world (task, seed, goal pose...); None: no simulator answers."""
        return self.query(keys.world_info(self.robot), None, timeout_s)

    def reset(self, task: str, seed: int, timeout_s: float = 20.0) -> dict[str, Any]:
        """Start a new episode in the simulator; its world JSON (with ``first_frame_index``)."""
        payload = encode_json({"task": task, "seed": int(seed)})
        world = self.query(keys.reset(self.robot), payload, timeout_s)
        if world is None:
            raise AgentQueryError(
                f"{keys.reset(self.robot)}: no reply within {timeout_s} s (is the simulated "
                "arm agent running?)"
            )
        return world
