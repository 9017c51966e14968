"""The embedded arm agent: an arm mission with ``robot.connection: sim`` starts
``i2s-flight agent xarm --sim`` in its own process and runs over loopback Zenoh.

1. Pick a free TCP port on 127.0.0.1 for the agent's Zenoh endpoint (``$I2S_AGENT_PORTS``,
   e.g. ``18050-18099``, keeps it to a range a test suite owns).
2. Start the agent (``--parent-pid``: it stops when the app is gone) and wait for its
   ``AGENT READY`` line; retry with a new port if the chosen one was taken meanwhile.
3. Stop it with SIGINT at the end.

With ``robot.agent_security`` the agent gets ``--security FILE`` and, when the file has
TLS, listens on ``tls/127.0.0.1:PORT`` (the core then connects with ``robot.security``).
"""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass

from i2s_flight.app.embedded import EmbeddedProcess, PortTaken, free_tcp_port, port_range_from_env
from mission_skills.schema_arm import ArmMission

PORTS_ENV = "I2S_AGENT_PORTS"
#: The agent renders the overhead camera only this often when the mission does not read it.
OVERHEAD_UNUSED_EVERY = 1_000_000


class AgentPortTaken(PortTaken):
    """The embedded agent could not bind its Zenoh port."""


@dataclass
class AgentOptions:
    robot: str = "xarm"
    task: str = "red_cube"
    seed: int = 0
    size: int = 96
    clock: str = "lockstep"
    rate_hz: float = 30.0
    overhead: bool = False  # render the overhead camera (every tick) for the core
    security: str | None = None  # the agent's security YAML (--security)
    privileged: bool = True  # False: agent --no-privileged (no renders, no true pose)


def agent_options(
    mission: ArmMission, task: str, seed: int = 0, privileged: bool = True
) -> AgentOptions:
    """The embedded agent an arm mission asks for (its robot and camera sections)."""
    return AgentOptions(
        robot=mission.robot.name,
        task=task,
        seed=seed,
        size=mission.camera.width,
        clock=mission.robot.clock,
        rate_hz=mission.robot.rate_hz,
        overhead=mission.camera.overhead,
        security=mission.robot.agent_security,
        privileged=privileged,
    )


class EmbeddedAgent(EmbeddedProcess):
    what = "arm agent"
    ready_prefix = "AGENT READY"
    port_taken = AgentPortTaken

    def __init__(self, options: AgentOptions) -> None:
        super().__init__()
        self.options = options
        self.new_ports()

    def new_ports(self) -> None:
        from i2s_flight.link.security import load_security

        span = port_range_from_env(PORTS_ENV)
        proto = "tls" if load_security(self.options.security).tls else "tcp"
        self.zenoh_endpoint = f"{proto}/127.0.0.1:{free_tcp_port(*(span or (None, None)))}"

    def command(self) -> list[str]:
        o = self.options
        return [
            sys.executable,
            "-m",
            "i2s_flight.app.cli",
            "agent",
            "xarm",
            "--sim",
            "--robot",
            o.robot,
            "--task",
            o.task,
            "--seed",
            str(o.seed),
            "--size",
            str(o.size),
            "--clock",
            o.clock,
            "--rate",
            str(o.rate_hz),
            "--overhead-every",
            str(1 if o.overhead else OVERHEAD_UNUSED_EVERY),
            "--listen",
            self.zenoh_endpoint,
            "--parent-pid",
            str(os.getpid()),
            *(["--security", o.security] if o.security else []),
            *([] if o.privileged else ["--no-privileged"]),
        ]

    def __enter__(self) -> EmbeddedAgent:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
