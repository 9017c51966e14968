"""The arm agent under Zenoh mutual TLS and access control, end to end: the real agent CLI
(``i2s-flight agent xarm --sim --security``) in its own process, the core's
:class:`~i2s_flight.robot.arm_link.ArmLink` over ``tls/127.0.0.1`` in this one, and two
unauthorised peers (a valid certificate with CN "intruder"; a plain TCP peer).

Shows: a twist published by an unauthorised Zenoh peer never reaches the vehicle (the arm
does not move, the agent never saw a command); the core's twist moves it. Plus the arm
mission's ``robot.security`` / ``agent_security`` validation.

Ports: Zenoh 18240-18259 on 127.0.0.1 belong to this module.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from i2s_flight.link import keys
from i2s_flight.link.codec import encode_twist
from i2s_flight.link.config import ZenohSettings, open_session
from i2s_flight.link.security import load_security
from i2s_flight.robot.arm_link import ArmLink
from i2s_flight.types import Twist
from tests.manipulation._agent import AgentProcess

pytest.importorskip("cryptography")

TLS_EP, TCP_EP = "tls/127.0.0.1:18240", "tcp/127.0.0.1:18241"
UP = (np.array([0.0, 0.0, 0.05]), np.zeros(3))  # 5 cm/s along the camera's optical axis


@pytest.fixture(scope="module")
def secured(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    from i2s_flight.link.certs import make_certs, write_security_files

    folder = tmp_path_factory.mktemp("certs")
    made = make_certs(folder, ["core", "agent", "intruder"])
    return write_security_files(made, folder)


def _session(endpoint: str, security: Path | None) -> Any:
    return open_session(ZenohSettings(connect=(endpoint,), extra=load_security(security).entries()))


def _position(link: ArmLink) -> np.ndarray:
    state = link.state()
    assert state is not None
    return np.asarray(state.T_base_cam[:3, 3], dtype=float)


def _wait(cond: Any, what: str, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.02)


@pytest.mark.timeout(120)
def test_an_unauthorised_peers_twist_never_moves_the_arm(secured: dict[str, Path]) -> None:
    agent = AgentProcess(
        ["--sim", "--clock", "realtime", "--size", "32", "--overhead-every", "1000000",
         "--listen", TLS_EP, "--listen", TCP_EP, "--security", str(secured["agent"])]
    )  # fmt: skip
    sessions: list[Any] = []
    try:
        agent.wait_ready()
        assert "security=tls+mtls+acl" in agent.wait_line("AGENT READY")
        # 1. The core (CN core, mTLS) and the two unauthorised peers, all connected.
        core = _session(TLS_EP, secured["core"])
        intruder = _session(TLS_EP, secured["intruder"])
        plain = _session(TCP_EP, None)
        sessions += [core, intruder, plain]
        link = ArmLink(core, "xarm").open()
        _wait(lambda: link.state() is not None, "the arm's state at the core")
        for name, s in (("intruder", intruder), ("plain", plain)):
            _wait(lambda s=s: len(list(s.info.peers_zid())) == 1, f"{name} connected")
        # 2. Both spray twists (30 Hz, 2 s): the arm stays put, no command was ever taken.
        p0 = _position(link)
        twist = encode_twist(*UP, seq=1, stamp_s=0.0)
        for _ in range(60):
            intruder.put(keys.twist_cmd("xarm"), twist)
            plain.put(keys.twist_cmd("xarm"), twist)
            time.sleep(1 / 30)
        time.sleep(0.3)
        state = link.state()
        assert state is not None
        moved_mm = 1000 * float(np.linalg.norm(_position(link) - p0))
        assert moved_mm < 1.0, f"the arm moved {moved_mm:.1f} mm on an intruder's twist"
        assert state.raw["cmd_seq"] is None and state.stopped, state.raw
        # 3. The core's twist moves it (the same key, the same payload shape).
        for seq in range(1, 31):
            link.publish_twist(Twist(*UP), seq=100 + seq, stamp_s=time.monotonic())
            time.sleep(1 / 30)
        _wait(lambda: (s := link.state()) is not None and s.raw["cmd_seq"] is not None, "a command")
        moved_mm = 1000 * float(np.linalg.norm(_position(link) - p0))
        state = link.state()
        assert state is not None and state.raw["cmd_seq"] > 100, state.raw
        assert moved_mm > 10.0, f"the core's twist moved the arm only {moved_mm:.1f} mm"
        print(f"\ncore's twists moved the arm {moved_mm:.0f} mm; the intruders' 120: 0")
        link.close()
    finally:
        for s in sessions:
            s.close()
        code = agent.stop()
    assert code == 0, agent.output()


def test_an_arm_mission_checks_its_security_files(secured: dict[str, Path], tmp_path: Path) -> None:
    from mission_skills.schema import MissionError, parse_mission
    from mission_skills.schema_arm import ArmMission

    core, agent = secured["core"], secured["agent"]
    base = "name: arm\nforesight: {backend: oracle}\nsteps:\n  - {skill: grasp}\n"

    def load(robot: str) -> ArmMission:
        m = parse_mission(f"robot: {robot}\n{base}", source="m.yaml")
        assert isinstance(m, ArmMission)
        return m

    m = load(f"{{connection: tls/127.0.0.1:7460, security: {core}}}")
    assert m.robot.security == str(core)
    m = load(f"{{connection: sim, task: red_cube, security: {core}, agent_security: {agent}}}")
    assert m.robot.agent_security == str(agent)
    for robot, message in (
        ("{connection: tls/127.0.0.1:7460}", "needs a security file with tls"),
        (f"{{connection: tcp/127.0.0.1:7460, agent_security: {agent}}}", "only with connection: sim"),
        (f"{{connection: sim, task: red_cube, agent_security: {agent}}}", "the core needs a security file"),
        ("{connection: sim, task: red_cube, security: /no/such.yaml}", "cannot read it"),
        ("{connection: udp/1.2.3.4:5}", "tls/HOST:PORT"),
    ):  # fmt: skip
        with pytest.raises(MissionError, match=message):
            load(robot)


def test_the_embedded_agent_listens_on_tls_with_its_security(secured: dict[str, Path]) -> None:
    from i2s_flight.app.embedded_agent import AgentOptions as EmbeddedOptions
    from i2s_flight.app.embedded_agent import EmbeddedAgent

    agent = EmbeddedAgent(EmbeddedOptions(security=str(secured["agent"])))
    assert agent.zenoh_endpoint.startswith("tls/127.0.0.1:")
    command = agent.command()
    assert command[command.index("--security") + 1] == str(secured["agent"])
    assert EmbeddedAgent(EmbeddedOptions()).zenoh_endpoint.startswith("tcp/127.0.0.1:")


@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_reach_mission_flies_over_mutual_tls_and_the_acl(
    secured: dict[str, Path], tmp_path: Path
) -> None:
    """``i2s-flight mission`` with ``robot.security`` and ``agent_security``: the embedded
    agent listens on tls/127.0.0.1 with the agent ACL, the core connects with its own
    certificate and ACL, and the reach succeeds as over plain TCP."""
    import json
    import os
    import subprocess
    import sys

    import yaml

    from i2s_flight.app.embedded_agent import PORTS_ENV
    from mission_skills.schema import MISSIONS_DIR

    data = yaml.safe_load((MISSIONS_DIR / "reach_red_cube.yaml").read_text())
    data["robot"].update(security=str(secured["core"]), agent_security=str(secured["agent"]))
    mission = tmp_path / "reach_red_cube_tls.yaml"
    mission.write_text(yaml.safe_dump(data, sort_keys=False))
    res = subprocess.run(
        [sys.executable, "-m", "i2s_flight.app.cli", "mission", str(mission), "--seed", "3",
         "--no-live", "--no-plots", "--out", str(tmp_path / "runs")],
        cwd=Path(__file__).resolve().parents[2],
        env=dict(os.environ, **{PORTS_ENV: "18250-18259"}),
        capture_output=True,
        text=True,
        timeout=230,
    )  # fmt: skip
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    (run,) = (tmp_path / "runs").iterdir()
    summary = json.loads((run / "summary.json").read_text())
    assert summary["connection"].startswith("tls/127.0.0.1:1825"), summary["connection"]
    assert summary["outcome"] == "reached", summary


def test_the_agent_cli_refuses_plaintext_off_loopback_and_a_bad_security_file(
    tmp_path: Path,
) -> None:
    from typer.testing import CliRunner

    from i2s_flight.app.cli import app

    bad = tmp_path / "bad.yaml"
    bad.write_text("acl: {allow: [{keys: ['i2s/**'], from: [core]}]}\n")
    for args, message in (
        (["--listen", "tcp/0.0.0.0:7460"], "plaintext Zenoh from other machines"),
        (["--security", str(tmp_path / "none.yaml")], "--security: security file"),
        (["--security", str(bad)], "only known under mutual TLS"),
        (["--listen", "tls/127.0.0.1:7460"], "needs a TLS certificate"),
    ):
        res = CliRunner().invoke(app, ["agent", "xarm", "--sim", *args])
        assert res.exit_code == 2, res.output
        assert message in " ".join(res.output.replace("│", " ").split()), res.output
