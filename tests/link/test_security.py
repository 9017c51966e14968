"""Zenoh TLS, mutual TLS and access control (i2s_flight.link.security, .certs) with real
Zenoh sessions on loopback and certificates made by ``make_certs``.

- The spec: TLS keys, ACL rules, and the errors that name the field.
- The loopback default: a plaintext listen endpoint off loopback is refused.
- TLS works with the made certificates, fails with another CA's; mutual TLS refuses a
  client without a certificate.
- The ACL, enforced by the receiver: twists from a peer whose certificate CN is not
  "core" (or from a plain TCP peer) never reach the agent-side subscriber, the core's do;
  frames from an intruder never reach the core-side subscriber, the agent's do.

Ports: Zenoh 18200-18239 on 127.0.0.1 belong to this module.
"""

from __future__ import annotations

import stat
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest

from i2s_flight.link import keys
from i2s_flight.link.certs import CertSet, common_name, make_certs, write_security_files
from i2s_flight.link.config import ZenohSettings, is_loopback, open_session
from i2s_flight.link.security import (
    TLS_PREFIX,
    AclSpec,
    SecurityError,
    SecuritySpec,
    agent_acl,
    core_acl,
    tls_entries,
)

pytest.importorskip("cryptography")

TWIST = keys.twist_cmd("xarm")
FRAME = keys.camera("xarm", "wrist")


def port(n: int) -> int:
    assert 0 <= n < 40, n
    return 18200 + n


# ---------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> CertSet:
    return make_certs(tmp_path_factory.mktemp("certs"), ["core", "agent", "intruder"])


@pytest.fixture(scope="module")
def other_ca(tmp_path_factory: pytest.TempPathFactory) -> CertSet:
    """A second CA with its own "core": same CN, not trusted."""
    return make_certs(tmp_path_factory.mktemp("other"), ["core"])


def tls_of(cs: CertSet, name: str | None, ca: CertSet | None = None) -> dict[str, Any]:
    """Friendly TLS keys for identity ``name`` of ``cs`` (None: no certificate)."""
    out: dict[str, Any] = {"ca": str((ca or cs).ca.cert)}
    if name is not None:
        out.update(cert=str(cs[name].cert), key=str(cs[name].key))
    return out


class Peer:
    """A real Zenoh session; what its subscriber got."""

    def __init__(self, settings: ZenohSettings, sub_key: str | None = None) -> None:
        self.session = open_session(settings)
        self.got: list[bytes] = []
        self._lock = threading.Lock()
        if sub_key is not None:
            self.session.declare_subscriber(sub_key, self._on)

    def _on(self, sample: Any) -> None:
        with self._lock:
            self.got.append(sample.payload.to_bytes())

    def received(self) -> list[bytes]:
        with self._lock:
            return list(self.got)

    def peers(self) -> int:
        return len(list(self.session.info.peers_zid()))

    def close(self) -> None:
        self.session.close()


@pytest.fixture
def peers() -> Iterator[Callable[..., Peer]]:
    made: list[Peer] = []

    def make(
        listen: tuple[str, ...] = (),
        connect: tuple[str, ...] = (),
        spec: SecuritySpec | None = None,
        sub: str | None = None,
    ) -> Peer:
        extra = (spec or SecuritySpec()).entries()
        p = Peer(ZenohSettings(listen=listen, connect=connect, extra=extra), sub)
        made.append(p)
        return p

    yield make
    for p in reversed(made):
        p.close()


def wait_for(cond: Callable[[], bool], timeout_s: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def put_until(
    sender: Peer, key: str, payload: bytes, receiver: Peer, timeout_s: float = 10.0
) -> bool:
    """Put every 50 ms until ``receiver`` got ``payload`` (routes take a moment to form)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        sender.session.put(key, payload)
        if wait_for(lambda: payload in receiver.received(), 0.05):
            return True
    return False


def _ask(peer: Peer, timeout_s: float = 2.0) -> list[bytes]:
    replies = peer.session.get("i2s/xarm/world", timeout=timeout_s)
    return [r.ok.payload.to_bytes() for r in replies if r.ok is not None]


def spray(sender: Peer, key: str, payload: bytes, n: int = 40) -> None:
    for _ in range(n):
        sender.session.put(key, payload)
        time.sleep(0.02)


# ---------------------------------------------------------------------------- the spec


def test_tls_entries_expand_the_friendly_keys_and_keep_zenohs_own() -> None:
    e = tls_entries({"ca": "/c/ca.pem", "cert": "/c/a.pem", "key": "/c/a.key"})
    assert e == {
        TLS_PREFIX + "root_ca_certificate": "/c/ca.pem",
        TLS_PREFIX + "listen_certificate": "/c/a.pem",
        TLS_PREFIX + "connect_certificate": "/c/a.pem",
        TLS_PREFIX + "listen_private_key": "/c/a.key",
        TLS_PREFIX + "connect_private_key": "/c/a.key",
        TLS_PREFIX + "enable_mtls": True,  # a client presents its certificate only then
    }
    assert (
        tls_entries({"cert": "/a", "key": "/b", "mtls": False})[TLS_PREFIX + "enable_mtls"] is False
    )
    assert tls_entries({"root_ca_certificate": "/x", "transport/link/tls/so_sndbuf": 1}) == {
        TLS_PREFIX + "root_ca_certificate": "/x",
        TLS_PREFIX + "so_sndbuf": 1,
    }


def test_the_acl_config_is_deny_by_default_with_one_allow_per_rule() -> None:
    cfg = agent_acl("xarm").config()
    assert cfg["enabled"] is True and cfg["default_permission"] == "deny"
    rules = {r["id"]: r for r in cfg["rules"]}
    assert "put" not in rules["open"]["messages"] and "delete" not in rules["open"]["messages"]
    assert rules["out"] == {"id": "out", "permission": "allow", "flows": ["egress"],
                            "messages": ["put", "delete", "query"], "key_exprs": ["**"]}  # fmt: skip
    assert rules["allow0"]["flows"] == ["ingress"]
    assert rules["allow0"]["key_exprs"] == ["i2s/xarm/cmd/**", "i2s/xarm/lockstep/ack"]
    assert rules["allow1"]["messages"] == ["query"] and "query" not in rules["open"]["messages"]
    assert {"id": "subject0", "cert_common_names": ["core"]} in cfg["subjects"]
    # Zenoh 1.10 takes it as it is (it checks the schema on insert).
    import json

    import zenoh

    zenoh.Config().insert_json5("access_control", json.dumps(cfg))
    # The YAML form reads back to the same spec.
    assert AclSpec.from_mapping(agent_acl("xarm").to_mapping()) == agent_acl("xarm")


@pytest.mark.parametrize(
    ("data", "message"),
    [
        ({"acl": {"allow": [{"keys": ["i2s/**"], "messages": ["pub"]}]}}, "acl.allow[0].messages: unknown message kind 'pub'"),
        ({"acl": {"allow": [{"from": ["core"]}]}}, "acl.allow[0].keys: missing"),
        ({"acl": {"allow": [{"keys": ["i2s//x"]}]}}, "acl.allow[0].keys: 'i2s//x' is not a Zenoh key expression"),
        ({"acl": {"allow": [{"keys": "i2s/**", "form": ["core"]}]}}, "acl.allow[0]: unknown field 'form'"),
        ({"acl": {"allow": [{"keys": ["i2s/**"], "messages": ["query"]}]}}, "'query' is not guarded"),
        ({"acl": {"allow": [{"keys": ["i2s/**"], "from": ["core"]}]}}, "only known under mutual TLS"),
        ({"tls": {"ca": "/no/such/ca.pem"}}, "tls.root_ca_certificate: no such file '/no/such/ca.pem'"),
        ({"tsl": {}}, "security: unknown field 'tsl'"),
    ],
)  # fmt: skip
def test_a_bad_spec_is_refused_naming_the_field(data: dict[str, Any], message: str) -> None:
    with pytest.raises(SecurityError, match=message.replace("[", r"\[").replace("]", r"\]")):
        SecuritySpec.from_mapping(data)


def test_a_security_file_takes_paths_relative_to_itself(certs: CertSet) -> None:
    files = write_security_files(certs, certs.ca.cert.parent, overwrite=True)
    spec = SecuritySpec.load(files["agent"])
    assert spec.tls[TLS_PREFIX + "listen_certificate"] == str(certs["agent"].cert)
    assert spec.acl == agent_acl("*", commanders=("core",))
    assert SecuritySpec.load(files["core"]).acl == core_acl(sources=("agent",))
    assert SecuritySpec.load(files["intruder"]).acl is None
    # `foresight serve --tls-config` takes the same file (its TLS part, same paths).
    assert tls_entries(files["agent"]) == SecuritySpec.load(files["agent"]).entries()
    assert tls_entries(files["intruder"]) == SecuritySpec.load(files["intruder"]).tls


def test_made_certificates_carry_their_name_and_private_keys_are_0600(certs: CertSet) -> None:
    from cryptography import x509

    ca = x509.load_pem_x509_certificate(certs.ca.cert.read_bytes())
    for name in ("core", "agent", "intruder"):
        assert common_name(certs[name].cert) == name
        leaf = x509.load_pem_x509_certificate(certs[name].cert.read_bytes())
        leaf.verify_directly_issued_by(ca)  # raises if not signed by this CA
        san = leaf.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
        assert "localhost" in san.get_values_for_type(x509.DNSName)
        assert stat.S_IMODE(certs[name].key.stat().st_mode) == 0o600
    assert stat.S_IMODE(certs.ca.key.stat().st_mode) == 0o600
    with pytest.raises(FileExistsError, match="--overwrite"):
        make_certs(certs.ca.cert.parent, ["core"])


def test_plaintext_listen_off_loopback_is_refused_unless_insecure() -> None:
    for ep in ("tcp/127.0.0.1:7447", "tcp/[::1]:7447", "tcp/localhost:7447", "udp/127.0.0.2:1"):
        assert is_loopback(ep), ep
        ZenohSettings(listen=(ep,))
    for ep in ("tcp/0.0.0.0:7450", "tcp/[::]:7447", "tcp/192.168.1.5:7460", "tcp/robot.lan:1"):
        assert not is_loopback(ep), ep
        with pytest.raises(ValueError, match="plaintext Zenoh from other machines.*--insecure"):
            ZenohSettings(listen=(ep,))
        assert ZenohSettings(listen=(ep,), insecure=True).insecure
    with pytest.raises(ValueError, match="needs a TLS certificate"):
        ZenohSettings(listen=("tls/0.0.0.0:7460",))
    ZenohSettings(listen=("tls/0.0.0.0:7460",), extra={TLS_PREFIX + "listen_certificate": "/c.pem"})
    ZenohSettings(connect=("tcp/192.168.1.5:7460",))  # connecting out is the peer's choice


# ---------------------------------------------------------------------------- TLS, mTLS


def test_tls_with_the_made_certificates_carries_a_put(certs: CertSet, peers: Any) -> None:
    ep = f"tls/127.0.0.1:{port(0)}"
    server = peers(
        listen=(ep,), spec=SecuritySpec(tls=tls_entries(tls_of(certs, "agent"))), sub=TWIST
    )
    client = peers(connect=(ep,), spec=SecuritySpec(tls=tls_entries(tls_of(certs, "core"))))
    assert put_until(client, TWIST, b"over tls", server)
    # Server-only TLS (no client certificate, no mTLS) works too.
    ep2 = f"tls/localhost:{port(1)}"
    one_way = {"ca": str(certs.ca.cert), "listen_certificate": str(certs["agent"].cert),
               "listen_private_key": str(certs["agent"].key)}  # fmt: skip
    server2 = peers(listen=(ep2,), spec=SecuritySpec(tls=tls_entries(one_way)), sub=TWIST)
    client2 = peers(connect=(ep2,), spec=SecuritySpec(tls=tls_entries({"ca": str(certs.ca.cert)})))
    assert put_until(client2, TWIST, b"one-way tls", server2)


def test_tls_fails_with_a_certificate_from_another_ca(
    certs: CertSet, other_ca: CertSet, peers: Any
) -> None:
    ep = f"tls/127.0.0.1:{port(2)}"
    server = peers(
        listen=(ep,), spec=SecuritySpec(tls=tls_entries(tls_of(certs, "agent"))), sub=TWIST
    )
    # A client that trusts our CA but shows the other CA's "core" (same CN) ...
    forged = peers(
        connect=(ep,), spec=SecuritySpec(tls=tls_entries(tls_of(other_ca, "core", ca=certs)))
    )
    # ... and one that trusts only the other CA (so it refuses our server).
    stranger = peers(connect=(ep,), spec=SecuritySpec(tls=tls_entries(tls_of(other_ca, "core"))))
    spray(forged, TWIST, b"forged")
    spray(stranger, TWIST, b"stranger")
    assert forged.peers() == 0 and stranger.peers() == 0 and server.peers() == 0
    assert server.received() == []


def test_mutual_tls_refuses_a_client_without_a_certificate(certs: CertSet, peers: Any) -> None:
    ep = f"tls/127.0.0.1:{port(3)}"
    server = peers(
        listen=(ep,), spec=SecuritySpec(tls=tls_entries(tls_of(certs, "agent"))), sub=TWIST
    )
    anonymous = peers(connect=(ep,), spec=SecuritySpec(tls=tls_entries(tls_of(certs, None))))
    spray(anonymous, TWIST, b"anonymous")
    assert anonymous.peers() == 0 and server.received() == []
    # The same server takes a client that has one.
    core = peers(connect=(ep,), spec=SecuritySpec(tls=tls_entries(tls_of(certs, "core"))))
    assert put_until(core, TWIST, b"core", server)


# ---------------------------------------------------------------------------- access control


def test_only_the_cores_twist_reaches_the_agent(certs: CertSet, peers: Any) -> None:
    """The agent listens on mTLS and on plain loopback TCP, with the agent ACL: an
    intruder with a valid certificate (CN intruder) and a plain peer are connected, their
    twists are dropped by the agent's Zenoh; the core's arrive."""
    tls_ep, tcp_ep = f"tls/127.0.0.1:{port(4)}", f"tcp/127.0.0.1:{port(5)}"
    agent_spec = SecuritySpec(tls=tls_entries(tls_of(certs, "agent")), acl=agent_acl("xarm"))
    agent = peers(listen=(tls_ep, tcp_ep), spec=agent_spec, sub="i2s/xarm/**")
    intruder = peers(
        connect=(tls_ep,), spec=SecuritySpec(tls=tls_entries(tls_of(certs, "intruder")))
    )
    plain = peers(connect=(tcp_ep,))
    core = peers(connect=(tls_ep,), spec=SecuritySpec(tls=tls_entries(tls_of(certs, "core"))))
    assert wait_for(lambda: agent.peers() == 3), "all three are connected: the ACL filters"
    assert put_until(core, TWIST, b"core 0", agent)
    spray(intruder, TWIST, b"intruder")
    spray(plain, TWIST, b"plain")
    intruder.session.put(keys.lockstep_ack("xarm"), b"1")  # acks are guarded too
    intruder.session.put(keys.gripper_cmd("xarm"), b"{}")
    assert put_until(core, TWIST, b"core 1", agent)
    time.sleep(0.3)
    assert set(agent.received()) == {b"core 0", b"core 1"}
    # Queries (reset, world, render) are the core's only too.
    agent.session.declare_queryable("i2s/xarm/world", lambda q: q.reply(q.key_expr, b"world"))
    assert wait_for(lambda: _ask(core) == [b"world"]), "the core's query is answered"
    assert _ask(intruder, 0.5) == [] and _ask(plain, 0.5) == []
    # Unguarded traffic still flows to everyone: the intruder sees the agent's frames.
    watcher = peers(connect=(tcp_ep,), sub=FRAME)
    assert put_until(agent, FRAME, b"frame", watcher)


def test_without_the_acl_the_same_intruder_gets_through(certs: CertSet, peers: Any) -> None:
    """The control for the test above: what stops the intruder is the ACL, not TLS."""
    tls_ep = f"tls/127.0.0.1:{port(7)}"
    agent = peers(
        listen=(tls_ep,), spec=SecuritySpec(tls=tls_entries(tls_of(certs, "agent"))), sub=TWIST
    )
    intruder = peers(
        connect=(tls_ep,), spec=SecuritySpec(tls=tls_entries(tls_of(certs, "intruder")))
    )
    assert put_until(intruder, TWIST, b"intruder", agent)


def test_only_the_agents_frames_reach_the_core(certs: CertSet, peers: Any) -> None:
    """The core (listening here so the intruder can reach it at all) with the core ACL:
    frames put by CN intruder never reach its subscriber; the agent's do."""
    ep = f"tls/127.0.0.1:{port(6)}"
    core_spec = SecuritySpec(tls=tls_entries(tls_of(certs, "core")), acl=core_acl(("agent",)))
    core = peers(listen=(ep,), spec=core_spec, sub="i2s/xarm/**")
    intruder = peers(connect=(ep,), spec=SecuritySpec(tls=tls_entries(tls_of(certs, "intruder"))))
    agent = peers(connect=(ep,), spec=SecuritySpec(tls=tls_entries(tls_of(certs, "agent"))))
    assert wait_for(lambda: core.peers() == 2)
    assert put_until(agent, FRAME, b"agent frame", core)
    spray(intruder, FRAME, b"fake frame")
    spray(intruder, keys.arm_state("xarm"), b"fake state")
    assert put_until(agent, FRAME, b"agent frame 2", core)
    time.sleep(0.3)
    assert set(core.received()) == {b"agent frame", b"agent frame 2"}


def test_certs_make_cli_writes_the_files_and_refuses_to_overwrite(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from i2s_flight.app.cli import app

    out = tmp_path / "certs"
    args = ["certs", "make", "--out", str(out), "--names", "core,agent", "--host", "10.0.0.7"]
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 0, res.output
    names = sorted(p.name for p in out.iterdir())
    assert names == ["agent.key", "agent.pem", "ca.key", "ca.pem", "core.key", "core.pem",
                     "security-agent.yaml", "security-core.yaml"]  # fmt: skip
    spec = SecuritySpec.load(out / "security-core.yaml")
    assert spec.acl == core_acl(sources=("agent",))  # no sitl made: only the agent
    res = CliRunner().invoke(app, args)
    assert res.exit_code == 2 and "--overwrite" in res.output, res.output
    res = CliRunner().invoke(app, ["certs", "make", "--out", str(out), "--names", "co re"])
    assert res.exit_code == 2 and "--names: 'co re' must match" in res.output, res.output
