"""Zenoh transport security in one place: TLS (optionally mutual) and access control, as
Zenoh config entries for :attr:`ZenohSettings.extra <i2s_flight.link.config.ZenohSettings>`.

A security spec is a small YAML file (``--security FILE``, or a mission's
``robot.security``); paths in it are relative to the file::

    tls:
      ca: certs/ca.pem          # trust only this CA
      cert: certs/agent.pem     # this process's certificate (CN = its name) ...
      key: certs/agent.key      # ... and key; with them mtls defaults to true
    acl:
      allow:                    # who may send what INTO this process
        - from: [core]          # certificate common names (needs mtls); omit: anyone
          keys: ["i2s/*/cmd/**", "i2s/*/lockstep/ack"]

How the ACL maps onto Zenoh's ``access_control`` (checked by experiment on 1.10.2, see
tests/link/test_security.py): ``default_permission: deny``; every message kind that is
not *guarded* (``guarded``, default ``[put, delete]``) is allowed both ways for every
subject, guarded kinds are allowed outgoing; a guarded kind coming in is allowed only
where an ``allow`` entry names its key (and, with ``from``, the sender's certificate CN).
So the receiver enforces: a twist from an intruder's session is dropped by the agent's
Zenoh before any callback runs, whatever the intruder's own config says.

Why the deny-by-default shape: Zenoh ranks an explicit deny above an explicit allow, so
"deny everyone, allow core" cannot be written as two rules; and a subject cannot say "any
CN but core". What is not listed is refused instead.

TLS keys: ``ca``, ``cert``, ``key``, ``mtls`` (``cert``/``key`` serve both the listening
and the connecting side), or Zenoh's own ``transport/link/tls`` keys
(``root_ca_certificate``, ``listen_certificate``, ...) or full config paths. A TLS client
presents its certificate only with ``enable_mtls: true`` (measured: without it the
listener logs "peer sent no certificates").
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

TLS_PREFIX = "transport/link/tls/"
ACL_KEY = "access_control"
#: Zenoh 1.x message kinds an ACL rule can name.
MESSAGES = (
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
)
DEFAULT_GUARDED = ("put", "delete")
#: Friendly TLS keys -> the Zenoh keys they set.
_TLS_ALIASES: dict[str, tuple[str, ...]] = {
    "ca": ("root_ca_certificate",),
    "cert": ("listen_certificate", "connect_certificate"),
    "key": ("listen_private_key", "connect_private_key"),
    "mtls": ("enable_mtls",),
    "verify_name": ("verify_name_on_connect",),
}
_FILE_KEYS = ("_certificate", "_private_key")


class SecurityError(ValueError):
    """A security spec that cannot be used; the message names the field and the value."""


# ---------------------------------------------------------------------------- TLS


def _read_mapping(path: Path, what: str) -> Mapping[str, Any]:
    import yaml

    try:
        data = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as e:
        raise SecurityError(f"{what} {str(path)!r}: cannot read it: {e}") from None
    if not isinstance(data, Mapping):
        raise SecurityError(f"{what} {str(path)!r}: expected a mapping, got {type(data).__name__}")
    return data


def tls_entries(tls: Mapping[str, Any] | str | Path | None) -> dict[str, Any]:
    """TLS as Zenoh config entries: a mapping (``{ca: PATH, cert: PATH, key: PATH}``, or
    Zenoh's ``{root_ca_certificate: PATH, enable_mtls: true, ...}``) or a YAML/JSON file
    holding one. Zenoh's short keys go under ``transport/link/tls/``; keys with a ``/``
    are full Zenoh config paths. With ``cert`` and no ``mtls``, mtls is on (a client only
    presents its certificate then). Use with ``tls/host:port`` endpoints."""
    if tls is None:
        return {}
    if isinstance(tls, (str, Path)):
        path = Path(tls)
        data = _read_mapping(path, "TLS config")
        # A security file (``i2s-flight certs make`` writes them) works here too, with its
        # paths taken from its own folder.
        if "tls" in data or "acl" in data:
            return SecuritySpec.load(path).entries()
        tls = data
    if not isinstance(tls, Mapping):
        raise SecurityError(f"tls: expected a mapping or a file path, got {type(tls).__name__}")
    out: dict[str, Any] = {}
    for k, v in tls.items():
        name = str(k)
        if name in _TLS_ALIASES:
            value = str(v) if name in ("ca", "cert", "key") else v
            out.update({TLS_PREFIX + z: value for z in _TLS_ALIASES[name]})
        else:
            out[name if "/" in name else TLS_PREFIX + name] = v
    if "cert" in tls and "mtls" not in tls and TLS_PREFIX + "enable_mtls" not in out:
        out[TLS_PREFIX + "enable_mtls"] = True
    return out


def check_tls_files(entries: Mapping[str, Any]) -> None:
    """Every certificate / key file the TLS entries name exists (SecurityError otherwise:
    Zenoh would only say so when the session opens, without the path)."""
    for k, v in entries.items():
        if k.startswith(TLS_PREFIX) and k.endswith(_FILE_KEYS) and not Path(str(v)).is_file():
            raise SecurityError(f"tls.{k[len(TLS_PREFIX) :]}: no such file {str(v)!r}")


def has_tls(extra: Mapping[str, Any], role: str = "listen") -> bool:
    """Whether Zenoh entries carry a TLS certificate for ``role`` (listen or connect)."""
    return bool(extra.get(f"{TLS_PREFIX}{role}_certificate"))


def mtls_on(extra: Mapping[str, Any]) -> bool:
    return extra.get(TLS_PREFIX + "enable_mtls") is True


# ---------------------------------------------------------------------------- access control


def _strings(value: Any, where: str) -> tuple[str, ...]:
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, Sequence) or not all(isinstance(x, str) and x for x in value):
        raise SecurityError(f"{where}: expected a list of non-empty strings, got {value!r}")
    return tuple(value)


def _check_messages(messages: Iterable[str], where: str) -> tuple[str, ...]:
    out = tuple(messages)
    bad = [m for m in out if m not in MESSAGES]
    if bad:
        raise SecurityError(f"{where}: unknown message kind {bad[0]!r} (expected {MESSAGES})")
    return out


def _check_key_expr(key: str, where: str) -> str:
    import zenoh

    try:
        zenoh.KeyExpr(key)
    except Exception as e:
        raise SecurityError(f"{where}: {key!r} is not a Zenoh key expression: {e}") from None
    return key


@dataclass(frozen=True)
class AllowRule:
    """Let ``messages`` on ``keys`` in from the peers that match: certificate common names
    ``from_cns`` (mTLS) and/or local ``interfaces`` (``lo``); neither = any peer."""

    keys: tuple[str, ...]
    from_cns: tuple[str, ...] = ()
    interfaces: tuple[str, ...] = ()
    messages: tuple[str, ...] = ("put",)

    @classmethod
    def from_mapping(cls, data: Any, where: str) -> AllowRule:
        if not isinstance(data, Mapping):
            raise SecurityError(f"{where}: expected a mapping, got {data!r}")
        unknown = set(data) - {"keys", "from", "interfaces", "messages"}
        if unknown:
            raise SecurityError(
                f"{where}: unknown field {sorted(unknown)[0]!r} (expected keys, from, "
                "interfaces, messages)"
            )
        if "keys" not in data:
            raise SecurityError(f"{where}.keys: missing (the key expressions to let in)")
        keys = tuple(
            _check_key_expr(k, f"{where}.keys") for k in _strings(data["keys"], f"{where}.keys")
        )
        return cls(
            keys=keys,
            from_cns=_strings(data.get("from", []), f"{where}.from"),
            interfaces=_strings(data.get("interfaces", []), f"{where}.interfaces"),
            messages=_check_messages(
                _strings(data.get("messages", ["put"]), f"{where}.messages"),
                f"{where}.messages",
            ),
        )


@dataclass(frozen=True)
class AclSpec:
    """Receiver-side access control (module docstring): ``guarded`` message kinds come in
    only as ``allow`` says; everything else flows."""

    allow: tuple[AllowRule, ...] = ()
    guarded: tuple[str, ...] = DEFAULT_GUARDED

    @classmethod
    def from_mapping(cls, data: Any, where: str = "acl") -> AclSpec:
        if not isinstance(data, Mapping):
            raise SecurityError(f"{where}: expected a mapping, got {data!r}")
        unknown = set(data) - {"allow", "guarded"}
        if unknown:
            raise SecurityError(
                f"{where}: unknown field {sorted(unknown)[0]!r} (expected allow, guarded)"
            )
        allow = data.get("allow", [])
        if not isinstance(allow, Sequence) or isinstance(allow, str):
            raise SecurityError(f"{where}.allow: expected a list of rules, got {allow!r}")
        guarded = _check_messages(
            _strings(data.get("guarded", list(DEFAULT_GUARDED)), f"{where}.guarded"),
            f"{where}.guarded",
        )
        rules = tuple(AllowRule.from_mapping(r, f"{where}.allow[{i}]") for i, r in enumerate(allow))
        for i, rule in enumerate(rules):
            stray = [m for m in rule.messages if m not in guarded]
            if stray:
                raise SecurityError(
                    f"{where}.allow[{i}].messages: {stray[0]!r} is not guarded (guarded: "
                    f"{list(guarded)}), so it is let in anyway"
                )
        return cls(allow=rules, guarded=guarded)

    def to_mapping(self) -> dict[str, Any]:
        """The YAML form (what :meth:`from_mapping` reads)."""
        allow: list[dict[str, Any]] = []
        for r in self.allow:
            entry: dict[str, Any] = {}
            if r.from_cns:
                entry["from"] = list(r.from_cns)
            if r.interfaces:
                entry["interfaces"] = list(r.interfaces)
            entry["keys"] = list(r.keys)
            if r.messages != ("put",):
                entry["messages"] = list(r.messages)
            allow.append(entry)
        out: dict[str, Any] = {"allow": allow}
        if self.guarded != DEFAULT_GUARDED:
            out["guarded"] = list(self.guarded)
        return out

    @property
    def uses_cns(self) -> bool:
        return any(r.from_cns for r in self.allow)

    def config(self) -> dict[str, Any]:
        """The ``access_control`` section of a Zenoh config."""
        open_kinds = [m for m in MESSAGES if m not in self.guarded]
        rules: list[dict[str, Any]] = []
        if open_kinds:
            rules.append({"id": "open", "permission": "allow", "flows": ["ingress", "egress"],
                          "messages": open_kinds, "key_exprs": ["**"]})  # fmt: skip
        rules.append({"id": "out", "permission": "allow", "flows": ["egress"],
                      "messages": list(self.guarded), "key_exprs": ["**"]})  # fmt: skip
        subjects: list[dict[str, Any]] = [{"id": "anyone"}]
        policies: list[dict[str, Any]] = [
            {"id": "everyone", "rules": [r["id"] for r in rules], "subjects": ["anyone"]}
        ]
        for i, allow in enumerate(self.allow):
            rules.append({"id": f"allow{i}", "permission": "allow", "flows": ["ingress"],
                          "messages": list(allow.messages), "key_exprs": list(allow.keys)})  # fmt: skip
            subject: dict[str, Any] = {"id": f"subject{i}"}
            if allow.from_cns:
                subject["cert_common_names"] = list(allow.from_cns)
            if allow.interfaces:
                subject["interfaces"] = list(allow.interfaces)
            subjects.append(subject)
            policies.append(
                {"id": f"policy{i}", "rules": [f"allow{i}"], "subjects": [f"subject{i}"]}
            )
        return {
            "enabled": True,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        }


def agent_acl(robot: str = "*", commanders: Sequence[str] = ("core",)) -> AclSpec:
    """The arm agent's (vehicle side's) ACL: only ``commanders`` (certificate CNs) may put
    twists, gripper commands and lockstep acks, or query it (reset, world, render)."""
    cns = tuple(commanders)
    keys = (f"i2s/{robot}/cmd/**", f"i2s/{robot}/lockstep/ack")
    return AclSpec(
        allow=(
            AllowRule(keys=keys, from_cns=cns),
            AllowRule(keys=(f"i2s/{robot}/**",), from_cns=cns, messages=("query",)),
        ),
        guarded=(*DEFAULT_GUARDED, "query"),
    )


def core_acl(sources: Sequence[str] = ("agent",), prefix: str = "i2s/**") -> AclSpec:
    """The core's ACL: only ``sources`` (the agent, the SITL shim: certificate CNs) may put
    frames, state and judge messages."""
    return AclSpec(allow=(AllowRule(keys=(prefix,), from_cns=tuple(sources)),))


# ---------------------------------------------------------------------------- the spec


@dataclass(frozen=True)
class SecuritySpec:
    """TLS entries (:func:`tls_entries`) and an optional :class:`AclSpec`."""

    tls: dict[str, Any] = field(default_factory=dict)
    acl: AclSpec | None = None

    def __post_init__(self) -> None:
        if self.acl is not None and self.acl.uses_cns and not mtls_on(self.tls):
            raise SecurityError(
                "acl.allow[].from: certificate common names are only known under mutual TLS: "
                "give tls with cert, key and mtls: true (or match by interfaces instead)"
            )

    @property
    def enabled(self) -> bool:
        return bool(self.tls) or self.acl is not None

    def entries(self) -> dict[str, Any]:
        """Zenoh config entries, for ``ZenohSettings.extra``."""
        out = dict(self.tls)
        if self.acl is not None:
            out[ACL_KEY] = self.acl.config()
        return out

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], base: Path | None = None) -> SecuritySpec:
        """``{tls: ..., acl: ...}``; relative TLS paths are taken from ``base``."""
        unknown = set(data) - {"tls", "acl"}
        if unknown:
            raise SecurityError(
                f"security: unknown field {sorted(unknown)[0]!r} (expected tls, acl)"
            )
        tls = tls_entries(data.get("tls"))
        if base is not None:
            tls = {
                k: str(base / v) if k.endswith(_FILE_KEYS) and not Path(str(v)).is_absolute() else v
                for k, v in tls.items()
            }
        check_tls_files(tls)
        acl = AclSpec.from_mapping(data["acl"]) if data.get("acl") is not None else None
        return cls(tls=tls, acl=acl)

    @classmethod
    def load(cls, path: str | Path) -> SecuritySpec:
        """A security YAML file (module docstring); SecurityError naming the field."""
        p = Path(path)
        return cls.from_mapping(_read_mapping(p, "security file"), base=p.parent)


def load_security(path: str | Path | None) -> SecuritySpec:
    """The spec in ``path``; an empty one (plain loopback) for None."""
    return SecuritySpec() if path is None else SecuritySpec.load(path)
