"""Test certificates for Zenoh TLS: one CA and one certificate + key per name
(``i2s-flight certs make``).

Each certificate's common name (CN) is its name: that is what the access-control rules of
:mod:`i2s_flight.link.security` match (``core``, ``agent``, ...). Every certificate is
valid for both ends of a link (server and client auth) on ``localhost`` / ``127.0.0.1`` /
``::1``, plus any extra host names or addresses given. Keys are EC P-256 (rustls, which
Zenoh uses, takes PKCS#8 PEM), written 0600.

These are *test* certificates: the CA key sits beside them. For a fielded system keep the
CA key off the vehicle (make the CA once, sign elsewhere).
"""

from __future__ import annotations

import datetime
import ipaddress
import os
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

DEFAULT_NAMES = ("core", "agent", "sitl", "foresight")
LOOPBACK_HOSTS = ("localhost", "127.0.0.1", "::1")
CA_NAME = "ca"
_NAME_RE = re.compile(r"^[A-Za-z0-9_\-.]+$")


@dataclass(frozen=True)
class CertFiles:
    """Where one identity's files are: its certificate and private key (PEM)."""

    name: str
    cert: Path
    key: Path


@dataclass(frozen=True)
class CertSet:
    """What :func:`make_certs` wrote: the CA and one :class:`CertFiles` per name."""

    ca: CertFiles
    identities: dict[str, CertFiles]

    def __getitem__(self, name: str) -> CertFiles:
        return self.identities[name]


def _crypto() -> Any:
    try:
        import cryptography  # noqa: F401
    except ImportError:
        raise RuntimeError(
            "making certificates needs the 'cryptography' package: pip install cryptography "
            "(it comes with i2s-flight[dev])"
        ) from None
    from cryptography import x509

    return x509


def check_names(names: Iterable[str]) -> tuple[str, ...]:
    """The identity names, checked: unique, [A-Za-z0-9_-.]+, not 'ca'."""
    out: list[str] = []
    for name in names:
        if not _NAME_RE.match(name):
            raise ValueError(f"--names: {name!r} must match [A-Za-z0-9_-.]+")
        if name == CA_NAME:
            raise ValueError(f"--names: {name!r} is the CA's own file name; pick another")
        if name in out:
            raise ValueError(f"--names: {name!r} is given twice")
        out.append(name)
    if not out:
        raise ValueError("--names: expected at least one name")
    return tuple(out)


def _write_private(path: Path, data: bytes) -> None:
    """Create ``path`` 0600 from the start (never world-readable, not even for a moment)."""
    path.unlink(missing_ok=True)
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "wb") as f:
        f.write(data)


def _san(hosts: Sequence[str]) -> Any:
    from cryptography import x509

    entries: list[Any] = []
    for host in hosts:
        try:
            entries.append(x509.IPAddress(ipaddress.ip_address(host)))
        except ValueError:
            entries.append(x509.DNSName(host))
    return x509.SubjectAlternativeName(entries)


def make_certs(
    out: Path,
    names: Iterable[str] = DEFAULT_NAMES,
    *,
    hosts: Sequence[str] = (),
    days: int = 365,
    overwrite: bool = False,
) -> CertSet:
    """Write ``ca.pem`` + ``ca.key`` and ``<name>.pem`` + ``<name>.key`` for every name to
    ``out``. ``hosts``: more SAN host names / IP addresses than the loopback ones.
    Refuses to replace existing files unless ``overwrite``."""
    x509 = _crypto()
    from cryptography.hazmat.primitives import hashes, serialization
    from cryptography.hazmat.primitives.asymmetric import ec
    from cryptography.x509.oid import ExtendedKeyUsageOID, NameOID

    names = check_names(names)
    if days < 1:
        raise ValueError(f"--days: expected >= 1, got {days}")
    out.mkdir(parents=True, exist_ok=True)
    targets = [out / f"{n}.{ext}" for n in (CA_NAME, *names) for ext in ("pem", "key")]
    existing = [str(p) for p in targets if p.exists()]
    if existing and not overwrite:
        raise FileExistsError(f"{', '.join(existing)} already exist (--overwrite replaces them)")

    now = datetime.datetime.now(datetime.timezone.utc) - datetime.timedelta(minutes=5)
    until = now + datetime.timedelta(days=days)

    def pem_key(key: Any) -> bytes:
        return bytes(
            key.private_bytes(
                serialization.Encoding.PEM,
                serialization.PrivateFormat.PKCS8,
                serialization.NoEncryption(),
            )
        )

    def write(name: str, cert: Any, key: Any) -> CertFiles:
        files = CertFiles(name, out / f"{name}.pem", out / f"{name}.key")
        files.cert.write_bytes(cert.public_bytes(serialization.Encoding.PEM))
        _write_private(files.key, pem_key(key))
        return files

    # 1. The CA: self-signed, may sign end-entity certificates only.
    ca_key = ec.generate_private_key(ec.SECP256R1())
    ca_subject = x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, "i2s-flight test CA")])
    ca_cert = (
        x509.CertificateBuilder()
        .subject_name(ca_subject)
        .issuer_name(ca_subject)
        .public_key(ca_key.public_key())
        .serial_number(x509.random_serial_number())
        .not_valid_before(now)
        .not_valid_after(until)
        .add_extension(x509.BasicConstraints(ca=True, path_length=0), critical=True)
        .add_extension(
            x509.KeyUsage(
                digital_signature=True,
                content_commitment=False,
                key_encipherment=False,
                data_encipherment=False,
                key_agreement=False,
                key_cert_sign=True,
                crl_sign=True,
                encipher_only=False,
                decipher_only=False,
            ),
            critical=True,
        )  # fmt: skip
        .add_extension(x509.SubjectKeyIdentifier.from_public_key(ca_key.public_key()), False)
        .sign(ca_key, hashes.SHA256())
    )
    ca = write(CA_NAME, ca_cert, ca_key)

    # 2. One leaf per name: CN = the name (what the ACL matches), SAN = where it runs.
    san = _san([*LOOPBACK_HOSTS, *hosts])
    identities: dict[str, CertFiles] = {}
    for name in names:
        key = ec.generate_private_key(ec.SECP256R1())
        cert = (
            x509.CertificateBuilder()
            .subject_name(x509.Name([x509.NameAttribute(NameOID.COMMON_NAME, name)]))
            .issuer_name(ca_subject)
            .public_key(key.public_key())
            .serial_number(x509.random_serial_number())
            .not_valid_before(now)
            .not_valid_after(until)
            .add_extension(x509.BasicConstraints(ca=False, path_length=None), critical=True)
            .add_extension(san, critical=False)
            .add_extension(
                x509.ExtendedKeyUsage(
                    [ExtendedKeyUsageOID.SERVER_AUTH, ExtendedKeyUsageOID.CLIENT_AUTH]
                ),
                critical=False,
            )
            .add_extension(
                x509.AuthorityKeyIdentifier.from_issuer_public_key(ca_key.public_key()), False
            )
            .sign(ca_key, hashes.SHA256())
        )
        identities[name] = write(name, cert, key)
    return CertSet(ca, identities)


def common_name(cert_path: Path) -> str:
    """The CN of a PEM certificate (what the access-control rules match)."""
    x509 = _crypto()
    from cryptography.x509.oid import NameOID

    cert = x509.load_pem_x509_certificate(Path(cert_path).read_bytes())
    attrs = cert.subject.get_attributes_for_oid(NameOID.COMMON_NAME)
    return str(attrs[0].value) if attrs else ""


#: Which made identities get an access-control preset in their security file, and from
#: whom they take guarded messages: the agent takes commands from the core only, the
#: core takes frames / state from the agent and the SITL shim only.
ACL_PRESETS: dict[str, tuple[str, ...]] = {"agent": ("core",), "core": ("agent", "sitl")}


def write_security_files(made: CertSet, out: Path, *, overwrite: bool = False) -> dict[str, Path]:
    """``security-<name>.yaml`` per identity, for ``--security``: its TLS files (relative
    to ``out``) and, for ``agent`` and ``core``, the ACL preset of :data:`ACL_PRESETS`."""
    import yaml

    from i2s_flight.link.security import agent_acl, core_acl

    written: dict[str, Path] = {}
    for name, files in made.identities.items():
        path = out / f"security-{name}.yaml"
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path} already exists (--overwrite replaces it)")
        spec: dict[str, Any] = {
            "tls": {"ca": made.ca.cert.name, "cert": files.cert.name, "key": files.key.name,
                    "mtls": True}
        }  # fmt: skip
        peers = [p for p in ACL_PRESETS.get(name, ()) if p in made.identities]
        if name == "agent" and peers:
            spec["acl"] = agent_acl(commanders=peers).to_mapping()
        elif name == "core" and peers:
            spec["acl"] = core_acl(sources=peers).to_mapping()
        header = f"# Zenoh security of '{name}' (i2s-flight certs make); use with --security.\n"
        path.write_text(header + yaml.safe_dump(spec, sort_keys=False))
        written[name] = path
    return written
