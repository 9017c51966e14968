"""``i2s-flight agent xarm``: build the arm backend by name, run the agent in the
foreground until SIGINT / SIGTERM (or until ``parent_pid`` is gone), stop cleanly.

Prints ``AGENT READY robot=<name> arm=<backend> clock=<clock> zenoh=<endpoints>
security=<none|tls|tls+mtls|...+acl>`` on stdout once every key is declared: a parent
process (a test, an embedded mission) waits for that line.

``--security FILE`` (docs/security.md): TLS / mutual TLS and the access control that lets
only the core's certificate put twists (:mod:`i2s_flight.link.security`).
"""

from __future__ import annotations

import logging
import signal
import threading
from dataclasses import dataclass, field
from typing import Any

from i2s_flight.link.config import ZenohSettings
from i2s_flight.link.security import SecuritySpec, load_security, mtls_on
from i2s_flight.registry import Registry
from manipulation.agent import DEFAULT_AGENT_ENDPOINT, ArmAgent
from manipulation.agent_safety import AgentLimits
from manipulation.arm import Arm, ArmError
from sitl.runner import process_alive  # the same parent check as `i2s-flight sitl`

log = logging.getLogger("manipulation.agent")

ARMS: Registry[Arm] = Registry("arm backend")


@ARMS.register("xarm-sim")
def _xarm_sim(task: str = "red_cube", seed: int = 0, image_size: int = 128) -> Arm:
    from manipulation.xarm_sim import XArmSim

    return XArmSim(task, seed, image_size=image_size)


@ARMS.register("xarm-real")
def _xarm_real(ip: str, **options: Any) -> Arm:
    from manipulation.xarm_real import XArmReal

    return XArmReal(ip, **options)


@dataclass
class AgentOptions:
    backend: str  # a name in ARMS
    backend_options: dict[str, Any] = field(default_factory=dict)
    robot: str = "xarm"
    listen: tuple[str, ...] = (DEFAULT_AGENT_ENDPOINT,)
    connect: tuple[str, ...] = ()
    clock: str = "lockstep"
    rate_hz: float = 30.0
    limits: AgentLimits = field(default_factory=AgentLimits)
    cameras: tuple[str, ...] = ("wrist", "overhead")
    overhead_every: int = 1
    parent_pid: int | None = None
    security: SecuritySpec = field(default_factory=SecuritySpec)
    insecure: bool = False  # allow a plaintext listen endpoint off loopback
    privileged: bool = True  # a simulator serves renders and the true pose (sim only)

    def zenoh(self) -> ZenohSettings:
        """The session settings (ValueError for a listen endpoint the security refuses)."""
        return ZenohSettings(
            listen=self.listen,
            connect=self.connect,
            extra=self.security.entries(),
            insecure=self.insecure,
        )

    def security_label(self) -> str:
        parts = ["tls+mtls" if mtls_on(self.security.tls) else "tls"] if self.security.tls else []
        parts += ["acl"] if self.security.acl is not None else []
        return "+".join(parts) or "none"


def options_from_cli(
    *,
    sim: bool,
    ip: str | None,
    task: str,
    seed: int,
    size: int,
    listen: list[str],
    connect: list[str],
    clock: str | None,
    robot: str,
    rate_hz: float,
    max_linear: float,
    max_angular: float,
    workspace: str | None,
    cmd_timeout: float,
    overhead_every: int,
    wrist_camera: str,
    overhead_camera: str | None,
    camera_vfov: float,
    tool_cam: str | None,
    gripper: bool,
    parent_pid: int | None,
    security: str | None = None,
    insecure: bool = False,
    privileged: bool = True,
) -> AgentOptions:
    """The CLI's flags as :class:`AgentOptions`; ValueError naming the flag if one is bad."""
    try:
        spec = load_security(security)
    except ValueError as e:
        raise ValueError(f"--security: {e}") from None
    if sim == (ip is not None):
        raise ValueError("give exactly one of --sim (the PyBullet xArm) or --ip ADDR (a real one)")
    if size < 8:
        raise ValueError(f"--size: expected >= 8 px, got {size}")
    box: dict[str, Any] = {}
    if workspace is not None:
        try:
            v = [float(x) for x in workspace.split(",")]
        except ValueError:
            v = []
        if len(v) != 6:
            raise ValueError(
                f"--workspace: expected xmin,ymin,zmin,xmax,ymax,zmax, got {workspace!r}"
            )
        box = {"workspace_min_m": tuple(v[:3]), "workspace_max_m": tuple(v[3:])}
    limits = AgentLimits(
        max_linear_m_s=max_linear,
        max_angular_rad_s=max_angular,
        command_timeout_s=cmd_timeout,
        **box,
    )
    common = dict(
        robot=robot,
        listen=tuple(listen) if listen or connect else (DEFAULT_AGENT_ENDPOINT,),
        connect=tuple(connect),
        rate_hz=rate_hz,
        limits=limits,
        overhead_every=overhead_every,
        parent_pid=parent_pid,
        security=spec,
        insecure=insecure,
        privileged=privileged,
    )
    if sim:
        return _checked(
            AgentOptions(
                backend="xarm-sim",
                backend_options={"task": task, "seed": seed, "image_size": size},
                clock=clock or "lockstep",
                **common,  # type: ignore[arg-type]
            )
        )
    if clock not in (None, "realtime"):
        raise ValueError(f"--clock: a real arm runs in realtime, got {clock!r}")
    camera = {"name": "opencv", "vfov_deg": camera_vfov, "width": size, "height": size}
    cameras = {"wrist": {**camera, "source": wrist_camera}}
    if overhead_camera is not None:
        cameras["overhead"] = {**camera, "source": overhead_camera}
    real: dict[str, Any] = {"cameras": cameras, "gripper": gripper}
    if tool_cam is not None:
        from manipulation.xarm_real import parse_tool_cam

        real["T_tool_cam"] = parse_tool_cam(tool_cam)
    return _checked(
        AgentOptions(
            backend="xarm-real",
            backend_options={"ip": ip, **real},
            clock="realtime",
            cameras=tuple(cameras),
            **common,  # type: ignore[arg-type]
        )
    )


def _checked(opts: AgentOptions) -> AgentOptions:
    """``opts`` once its endpoints pass the security check (a plaintext listen endpoint
    off loopback is refused: ValueError naming it)."""
    opts.zenoh()
    return opts


def run_agent(opts: AgentOptions) -> int:
    """The agent process: 0 after a clean stop, 1 if the loop died, 2 on a setup error."""
    # 1. The arm, then the agent (both may refuse: bad options, no controller).
    try:
        arm = ARMS.create(opts.backend, **opts.backend_options)
    except (ArmError, ValueError, KeyError, OSError) as e:
        log.error("agent: cannot start %s: %s", opts.backend, e)
        return 2
    agent: ArmAgent | None = None
    try:
        agent = ArmAgent(
            arm,
            robot=opts.robot,
            zenoh=opts.zenoh(),
            clock=opts.clock,
            rate_hz=opts.rate_hz,
            limits=opts.limits,
            cameras=opts.cameras,
            overhead_every=opts.overhead_every,
            privileged=opts.privileged,
        )
        agent.open()
    except Exception as e:  # a bad option, an endpoint already taken
        log.error("agent: %s: %s", type(e).__name__, e)
        if agent is not None:
            agent.close()
        arm.close()
        return 2
    # 2. Run until told to stop.
    stop = threading.Event()
    previous = signal.signal(signal.SIGINT, lambda *_: stop.set())
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    agent.start()
    endpoints = ",".join([*opts.listen, *opts.connect]) or "none"
    print(
        f"AGENT READY robot={opts.robot} arm={arm.name} clock={opts.clock} zenoh={endpoints} "
        f"security={opts.security_label()}",
        flush=True,
    )
    code = 0
    try:
        while not stop.wait(0.1):
            if opts.parent_pid is not None and not process_alive(opts.parent_pid):
                log.warning("agent: parent process %d is gone; stopping", opts.parent_pid)
                break
            if not agent.running:
                log.error("agent: the loop died: %r", agent.error)
                code = 1
                break
    finally:
        # 3. The arm gets a zero velocity (the loop's last act), then everything closes.
        agent.close()
        arm.close()
        signal.signal(signal.SIGINT, previous)
    if code == 0:
        log.info("agent: stopped cleanly (%s)", agent.status_line())
    return code
