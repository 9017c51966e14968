"""Shared pieces of the arm agent tests: the agent CLI in a subprocess, and a core-side
client over loopback Zenoh.

Ports: Zenoh TCP 18000-18049 on 127.0.0.1 belong to the agent tests
(tests/manipulation/test_agent.py: 18000-18019; test_xarm_real.py: 18020-18029).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from i2s_flight.link import keys
from i2s_flight.link.codec import (
    decode_frame,
    decode_json,
    encode_json,
    encode_pose,
    encode_twist,
)
from i2s_flight.link.config import ZenohSettings, open_session
from i2s_flight.types import Frame
from sitl.camera import pose_from_T

ROOT = Path(__file__).resolve().parents[2]


def endpoint(port: int) -> str:
    assert 18000 <= port <= 18049, port
    return f"tcp/127.0.0.1:{port}"


class AgentProcess:
    """``python -m i2s_flight.app.cli agent xarm ARGS`` with its output (stdout and stderr
    together) collected line by line."""

    def __init__(self, args: list[str]) -> None:
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "i2s_flight.app.cli", "agent", "xarm", *args],
            cwd=ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines: list[str] = []
        self.ready = threading.Event()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))
            if line.startswith("AGENT READY "):
                self.ready.set()

    def wait_ready(self, timeout_s: float = 60.0) -> None:
        t0 = time.monotonic()
        while not self.ready.wait(0.1):
            if self.proc.poll() is not None or time.monotonic() - t0 > timeout_s:
                self.stop()
                raise AssertionError("the agent did not print AGENT READY:\n" + self.output())

    def output(self, last: int = 80) -> str:
        return "\n".join(self.lines[-last:])

    def wait_line(self, needle: str, timeout_s: float = 5.0, after: int = 0) -> str:
        """The first output line from ``after`` on that contains ``needle``."""
        t0 = time.monotonic()
        while time.monotonic() - t0 < timeout_s:
            for line in self.lines[after:]:
                if needle in line:
                    return line
            time.sleep(0.02)
        raise AssertionError(f"no line with {needle!r} within {timeout_s} s:\n{self.output()}")

    def stop(self, timeout_s: float = 15.0) -> int:
        """SIGTERM, then SIGKILL if it does not end within ``timeout_s``; the exit status."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
        self._reader.join(5)
        return int(self.proc.returncode)


class ArmClient:
    """The core's side of the contract, in the test process: frames, state and judge in
    (bounded buffers), twists, gripper, acks and queries out.

    ``lockstep``: on every wrist frame, first send ``twist_for(frame)`` (if set), then ack
    the frame, at once in Zenoh's callback: the fastest possible core.
    """

    def __init__(self, port: int, robot: str = "xarm", lockstep: bool = False) -> None:
        self.robot = robot
        self.session = open_session(ZenohSettings.client(endpoint(port)))
        self.frames: dict[str, deque[tuple[float, Frame]]] = {
            c: deque(maxlen=400) for c in ("wrist", "overhead")
        }
        self.counts = {"wrist": 0, "overhead": 0}
        self.states: deque[dict[str, Any]] = deque(maxlen=2000)
        self.judges: deque[dict[str, Any]] = deque(maxlen=50)
        self.lockstep = lockstep
        self.twist_for: Callable[[Frame], tuple[Any, Any, str] | None] | None = None
        self._seq = 0
        self.sent_for: dict[int, int] = {}  # wrist frame index -> seq of the twist sent for it
        self._lock = threading.Lock()
        s = self.session
        self._twist = s.declare_publisher(keys.twist_cmd(robot))
        self._gripper = s.declare_publisher(keys.gripper_cmd(robot))
        self._ack = s.declare_publisher(keys.lockstep_ack(robot))
        self._subs = [
            s.declare_subscriber(keys.camera(robot, c), self._on_frame(c)) for c in self.frames
        ]
        self._subs.append(s.declare_subscriber(keys.arm_state(robot), self._on_state))
        self._subs.append(s.declare_subscriber(keys.judge(robot), self._on_judge))

    def _on_frame(self, camera: str) -> Callable[[Any], None]:
        def on_sample(sample: Any) -> None:
            frame = decode_frame(sample.payload.to_bytes())
            with self._lock:
                self.frames[camera].append((time.monotonic(), frame))
                self.counts[camera] += 1
            if camera == "wrist" and self.lockstep:
                twist = self.twist_for(frame) if self.twist_for is not None else None
                if twist is not None:
                    self.sent_for[frame.index] = self.send_twist(*twist)
                self._ack.put(encode_json({"index": frame.index}))

        return on_sample

    def _on_state(self, sample: Any) -> None:
        self.states.append(decode_json(sample.payload.to_bytes()))

    def _on_judge(self, sample: Any) -> None:
        self.judges.append(decode_json(sample.payload.to_bytes()))

    # --- out --------------------------------------------------------------------------
    def send_twist(self, v_m_s: Any, w_rad_s: Any, frame: str = "camera") -> int:
        with self._lock:
            self._seq += 1
            seq = self._seq
        self._twist.put(
            encode_twist(v_m_s, w_rad_s, seq=seq, stamp_s=time.monotonic(), frame=frame)
        )
        return seq

    def put_twist_bytes(self, data: bytes) -> None:
        self._twist.put(data)

    def gripper(self, payload: bytes) -> None:
        self._gripper.put(payload)

    def ack(self, payload: bytes) -> None:
        self._ack.put(payload)

    def query(self, key: str, payload: bytes | None = None, timeout_s: float = 10.0) -> bytes:
        """The reply's payload; AssertionError with the agent's message on an error reply."""
        for reply in self.session.get(key, payload=payload, timeout=timeout_s):
            if reply.ok is not None:
                return bytes(reply.ok.payload.to_bytes())
            raise AssertionError(f"error reply: {reply.err.payload.to_string()}")
        raise TimeoutError(f"no reply on {key} within {timeout_s} s")

    def query_error(self, key: str, payload: bytes | None) -> str:
        for reply in self.session.get(key, payload=payload, timeout=10.0):
            if reply.ok is None:
                return str(reply.err.payload.to_string())
            raise AssertionError(f"expected an error reply on {key}, got a reply")
        raise TimeoutError(f"no reply on {key}")

    def world(self) -> dict[str, Any]:
        return decode_json(self.query(keys.world_info(self.robot)))

    def reset(self, task: str = "red_cube", seed: int = 0) -> dict[str, Any]:
        return decode_json(
            self.query(keys.reset(self.robot), encode_json({"task": task, "seed": seed}))
        )

    def render(self, T_base_cam: np.ndarray) -> Frame:
        pose = pose_from_T(T_base_cam, parent="base", child="cam_wrist")
        return decode_frame(self.query(keys.render(self.robot, "wrist"), encode_pose(pose)))

    # --- waiting ----------------------------------------------------------------------
    def wait_for(self, what: str, predicate: Callable[[], bool], timeout_s: float = 10.0) -> None:
        t0 = time.monotonic()
        while not predicate():
            if time.monotonic() - t0 > timeout_s:
                raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")
            time.sleep(0.01)

    def wrist_after(self, index: int, timeout_s: float = 10.0) -> Frame:
        """The first wrist frame with an index >= ``index``."""
        found: list[Frame] = []

        def seen() -> bool:
            with self._lock:
                found[:] = [f for _, f in self.frames["wrist"] if f.index >= index]
            return bool(found)

        self.wait_for(f"wrist frame {index}", seen, timeout_s)
        return found[0]

    def latest(self, camera: str = "wrist") -> Frame:
        self.wait_for(f"a {camera} frame", lambda: bool(self.frames[camera]))
        with self._lock:
            return self.frames[camera][-1][1]

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.session.close()
