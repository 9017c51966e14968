"""A real simulated arm agent (``ArmAgent`` over ``XArmSim``) in a thread of the test process,
and a Zenoh relay in front of it that a test can cut, to break the link one stream at a
time (the wrist camera, the state) while the agent itself runs on.

The relay republishes the agent's ``i2s/xarm/...`` keys as ``i2s/relay/...`` (wrist frames,
state, judge) and the core's ``i2s/relay/cmd/...`` back (twists, gripper, acks); a runtime
built for robot ``relay`` sees an ordinary agent. The relay lives in the core's session; it
records every twist the core publishes, as it is forwarded to the agent.

Zenoh TCP 18080-18089 on 127.0.0.1 belong to tests/app's arm tests.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any

from i2s_flight.link import keys
from i2s_flight.link.codec import TwistCommand, decode_twist
from i2s_flight.link.config import ZenohSettings, open_session
from manipulation.agent import ArmAgent
from manipulation.xarm_sim import XArmSim

AGENT, RELAY = "xarm", "relay"
RELAYED_OUT = ("camera/wrist", "state", "judge")  # agent -> core
RELAYED_IN = ("cmd/twist", "cmd/gripper", "lockstep/ack")  # core -> agent


def endpoint(port: int) -> str:
    assert 18080 <= port <= 18089, f"tests/app's arm tests own 18080-18089, got {port}"
    return f"tcp/127.0.0.1:{port}"


@contextmanager
def running_agent(
    port: int, *, clock: str = "realtime", rate_hz: float = 30.0, size: int = 64, seed: int = 2
) -> Iterator[ArmAgent]:
    arm = XArmSim("red_cube", seed, image_size=size)
    agent = ArmAgent(
        arm,
        robot=AGENT,
        zenoh=ZenohSettings.server(endpoint(port)),
        clock=clock,
        rate_hz=rate_hz,
        cameras=("wrist",),
    )
    agent.start()
    try:
        yield agent
    finally:
        agent.close()
        arm.close()
        assert agent.error is None, f"the agent loop died: {agent.error!r}"


@dataclass
class Relay:
    """Forwards between ``i2s/xarm/*`` and ``i2s/relay/*``; ``cut(stream)`` stops one."""

    session: Any
    cut_streams: set[str] = field(default_factory=set)
    last_forward_wall: dict[str, float] = field(default_factory=dict)
    twists: list[tuple[float, TwistCommand]] = field(default_factory=list)  # (wall, twist)
    _subs: list[Any] = field(default_factory=list)
    _pubs: list[Any] = field(default_factory=list)
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _closing: bool = False

    def start(self) -> Relay:
        s = self.session
        for stream in RELAYED_OUT:
            self._forward(stream, f"i2s/{AGENT}/{stream}", f"i2s/{RELAY}/{stream}")
        for stream in RELAYED_IN:
            self._forward(stream, f"i2s/{RELAY}/{stream}", f"i2s/{AGENT}/{stream}")
        self._subs.append(s.declare_subscriber(keys.twist_cmd(RELAY), self._record_twist))
        return self

    def _forward(self, stream: str, src: str, dst: str) -> None:
        pub = self.session.declare_publisher(dst, express=True)

        def on_sample(sample: Any) -> None:
            if stream in self.cut_streams or self._closing:
                return
            pub.put(sample.payload.to_bytes())
            self.last_forward_wall[stream] = time.monotonic()

        self._pubs.append(pub)
        self._subs.append(self.session.declare_subscriber(src, on_sample))

    def _record_twist(self, sample: Any) -> None:
        t = decode_twist(sample.payload.to_bytes())
        with self._lock:
            self.twists.append((time.monotonic(), t))

    def cut(self, stream: str) -> float:
        """Stop forwarding ``stream``; returns the wall time of its last forwarded sample."""
        self.cut_streams.add(stream)
        time.sleep(0.05)  # let a callback in flight finish
        return self.last_forward_wall.get(stream, time.monotonic())

    def recorded(self) -> list[tuple[float, TwistCommand]]:
        with self._lock:
            return list(self.twists)

    def close(self) -> None:
        # Subscribers first (no callback runs on afterwards), then their publishers.
        self._closing = True
        for sub in self._subs:
            _undeclare(sub)
        time.sleep(0.05)  # a callback already running finishes its put
        for pub in self._pubs:
            _undeclare(pub)


def _undeclare(part: Any) -> None:
    """Zenoh refuses ("Already borrowed") while another thread is inside the object."""
    for _ in range(50):
        try:
            part.undeclare()
            return
        except RuntimeError:
            time.sleep(0.01)
    part.undeclare()


@contextmanager
def core_with_relay(port: int) -> Iterator[tuple[Any, Relay]]:
    """The core's session and a relay in it: Zenoh delivers a session's publications to its
    own subscribers, and two client peers of the agent would not route to each other."""
    session = core_session(port)
    relay = Relay(session).start()
    try:
        yield session, relay
    finally:
        relay.close()
        session.close()


def core_session(port: int) -> Any:
    return open_session(ZenohSettings.client(endpoint(port)))
