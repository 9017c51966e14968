"""MAVLink 2 message signing: the secret key, and pymavlink's signing with two fixes.

A key is 32 secret bytes shared by the app and the autopilot. It comes from

* a **file** readable by its owner only (mode 0600 or 0400; anything readable or writable
  by group or others is refused, naming the path and the mode). The file holds the key
  as 64 hex characters (what ``i2s-flight keys mavlink --out PATH`` writes), as base64
  of the 32 bytes (44 characters, what MAVProxy and QGroundControl users often paste), or
  as the 32 raw bytes (PX4's own key store starts with them); surrounding whitespace is
  ignored; or
* an **environment variable** (``I2S_MAVLINK_KEY`` by default) holding hex or base64.

Never from a mission file in clear (:mod:`mission_skills.schema` refuses that).

Signing itself is pymavlink's (``MAVLink.signing``: HMAC-SHA256 over the packet, 48-bit
signature, ``(link_id, sysid, compid)`` streams whose timestamps must grow, a new stream
at most one minute behind our clock). :class:`SignedLink` switches it on for one
``MAVLink`` object and adds only what pymavlink leaves out:

1. pymavlink stores a packet's timestamp as the stream's latest *before* it checks the
   signature, so one forged packet with a timestamp far in the future would lock the
   real sender's stream out for good. We put the stream's timestamp back when the
   check fails (the MAVLink C library only advances it after a good signature).
2. pymavlink's own timestamp only moves by one per packet sent (or up to a received
   one); the MAVLink spec wants it to follow the clock, or a receiver that restarts
   would see our stream as more than a minute old. :meth:`SignedLink.tick` moves it up to
   the wall clock.
3. It counts refusals by reason (``unsigned``, ``replay``, ``stale``, ``bad_signature``)
   and message id, for statistics and rate-limited logs.

Timestamps are MAVLink units: 10 microseconds since 2015-01-01 00:00 UTC.
"""

from __future__ import annotations

import base64
import binascii
import hashlib
import hmac
import logging
import os
import re
import secrets
import stat
import sys
import time
from collections import Counter
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

log = logging.getLogger(__name__)

KEY_LEN = 32
KEY_ENV = "I2S_MAVLINK_KEY"
MAVLINK_EPOCH_UNIX_S = 1420070400  # 2015-01-01 00:00:00 UTC
TIMESTAMP_UNITS_PER_S = 100_000  # 10 us
NEW_STREAM_MAX_AGE = 60 * TIMESTAMP_UNITS_PER_S  # the spec's one minute (pymavlink's 6000*1000)
# Accepted unsigned even with signing on: radio modems inject RADIO_STATUS (109) and the
# old RADIO (166) themselves and cannot sign (PX4's and ArduPilot's allow-lists).
UNSIGNED_ALLOWED: frozenset[int] = frozenset({109, 166})
REFUSAL_REASONS = ("unsigned", "replay", "stale", "bad_signature")
_HEX_RE = re.compile(r"^[0-9a-fA-F]{64}$")
_B64_RE = re.compile(r"^[A-Za-z0-9+/]{43}=$")
_ENV_NAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")


class SigningKeyError(ValueError):
    """A key that cannot be used: missing, malformed, or in a file others can read."""


def mavlink_timestamp_now(unix_s: float | None = None) -> int:
    """The signing timestamp for ``unix_s`` (default: now): 10 us units since 2015-01-01."""
    t = time.time() if unix_s is None else unix_s
    return max(0, int((t - MAVLINK_EPOCH_UNIX_S) * TIMESTAMP_UNITS_PER_S))


def looks_like_key(text: str) -> bool:
    """64 hex characters or base64 of 32 bytes: what a key written in clear looks like."""
    s = text.strip()
    return bool(_HEX_RE.match(s) or _B64_RE.match(s))


def parse_key(data: bytes | str, where: str) -> bytes:
    """The 32 key bytes from hex (64 characters), base64 (44) or, for bytes, 32 raw bytes."""
    raw = data.encode() if isinstance(data, str) else data
    text = raw.strip()
    if _HEX_RE.match(text.decode("ascii", "replace")):
        return bytes.fromhex(text.decode("ascii"))
    if _B64_RE.match(text.decode("ascii", "replace")):
        try:
            key = base64.b64decode(text, validate=True)
        except binascii.Error:
            key = b""
        if len(key) == KEY_LEN:
            return key
    if isinstance(data, bytes) and len(data) in (KEY_LEN, KEY_LEN + 8):
        return data[:KEY_LEN]  # raw bytes; 40 = PX4's key store (key, then uint64 timestamp)
    raise SigningKeyError(
        f"{where}: expected a 32-byte MAVLink signing key as 64 hex characters, base64 "
        f"(44 characters) or 32 raw bytes; got {len(text)} characters/bytes "
        f"(make one with: i2s-flight keys mavlink --out PATH)"
    )


@dataclass(frozen=True)
class SigningKey:
    """A MAVLink 2 signing key and where it came from. ``repr`` never shows the secret."""

    secret: bytes = field(repr=False)
    source: str = "?"
    link_id: int = 0

    def __post_init__(self) -> None:
        if len(self.secret) != KEY_LEN:
            raise SigningKeyError(
                f"{self.source}: a key is {KEY_LEN} bytes, got {len(self.secret)}"
            )
        if not 0 <= self.link_id <= 255:
            raise SigningKeyError(f"{self.source}: link_id must be 0..255, got {self.link_id}")
        if self.secret == bytes(KEY_LEN):
            # An all-zero key means "signing off" in SETUP_SIGNING: never a real key.
            raise SigningKeyError(f"{self.source}: the all-zero key is not a key")

    @property
    def fingerprint(self) -> str:
        """First 8 hex digits of SHA-256(key): tells keys apart in logs without leaking them."""
        return hashlib.sha256(self.secret).hexdigest()[:8]

    def with_link_id(self, link_id: int) -> SigningKey:
        return SigningKey(self.secret, self.source, link_id)


def check_key_file_mode(path: Path) -> None:
    """Refuse a key file that is not a regular file or that group or others can access."""
    try:
        st = path.stat()
    except OSError as e:
        raise SigningKeyError(f"MAVLink key file {path}: cannot read it: {e.strerror}") from None
    if not stat.S_ISREG(st.st_mode):
        raise SigningKeyError(f"MAVLink key file {path}: not a regular file")
    mode = stat.S_IMODE(st.st_mode)
    if mode & 0o077:
        raise SigningKeyError(
            f"MAVLink key file {path}: mode {mode:04o} lets group or others read or change "
            f"the key; allowed: 0600 or 0400 (chmod 600 {path})"
        )


def load_key_file(path: str | Path, link_id: int = 0) -> SigningKey:
    """The key in ``path`` (mode 0600/0400 only; hex, base64 or 32 raw bytes)."""
    p = Path(path).expanduser()
    check_key_file_mode(p)
    where = f"MAVLink key file {p}"
    try:
        data = p.read_bytes()
    except OSError as e:
        raise SigningKeyError(f"{where}: cannot read it: {e.strerror}") from None
    return SigningKey(parse_key(data, where), where, link_id)


def load_key_env(name: str = KEY_ENV, link_id: int = 0) -> SigningKey:
    """The key in environment variable ``name`` (hex or base64)."""
    if not _ENV_NAME_RE.match(name):
        raise SigningKeyError(f"MAVLink key variable: {name!r} is not an environment variable name")
    value = os.environ.get(name)
    where = f"environment variable ${name}"
    if not value:
        raise SigningKeyError(f"{where}: not set (or empty); expected the MAVLink key in hex")
    return SigningKey(parse_key(value.strip(), where), where, link_id)


def resolve_key(
    key_file: str | Path | None = None, key_env: str | None = None, link_id: int = 0
) -> SigningKey | None:
    """The key from a file or an environment variable (at most one of them); None: no signing."""
    if key_file is not None and key_env is not None:
        raise SigningKeyError("MAVLink signing: give a key file or a key variable, not both")
    if key_file is not None:
        return load_key_file(key_file, link_id)
    if key_env is not None:
        return load_key_env(key_env, link_id)
    return None


def write_key_file(
    path: str | Path, secret: bytes | None = None, overwrite: bool = False
) -> SigningKey:
    """Write a key (a new random one by default) as hex to ``path``, created with mode 0600.

    An existing file is refused unless ``overwrite``: losing a key locks you out of the
    vehicles that hold it."""
    p = Path(path).expanduser()
    key = SigningKey(secret if secret is not None else secrets.token_bytes(KEY_LEN), str(p))
    flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
    try:
        # A new folder is private too (~/.config/i2s/): the key's name is no one's business.
        p.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        fd = os.open(p, flags, 0o600)
    except FileExistsError:
        raise SigningKeyError(
            f"MAVLink key file {p}: exists; refusing to overwrite a key"
        ) from None
    except OSError as e:
        raise SigningKeyError(f"MAVLink key file {p}: cannot create it: {e.strerror}") from None
    try:
        os.fchmod(fd, 0o600)  # an overwritten file keeps its old mode otherwise
        os.write(fd, (key.secret.hex() + "\n").encode("ascii"))
    finally:
        os.close(fd)
    return SigningKey(key.secret, f"MAVLink key file {p}")


@dataclass(frozen=True)
class Refusal:
    reason: str  # one of REFUSAL_REASONS
    msg_id: int
    msg_name: str


class SignedLink:
    """pymavlink signing switched on for one ``MAVLink`` object (``mav``), see the module doc.

    ``sign_outgoing``: sign what ``mav`` packs. ``stream_timestamps``: share one table of
    stream timestamps between several objects (links) of one vehicle, so that a packet
    captured on one link cannot be replayed on another. ``on_refusal`` is called (on the
    parsing thread) for every refused message.
    """

    def __init__(
        self,
        mav: Any,
        key: SigningKey,
        *,
        sign_outgoing: bool = True,
        allow_unsigned: Iterable[int] = UNSIGNED_ALLOWED,
        initial_timestamp: int | None = None,
        stream_timestamps: dict[tuple[int, int, int], int] | None = None,
        on_refusal: Callable[[Refusal], None] | None = None,
    ) -> None:
        self.mav = mav
        self.key = key
        self.allow_unsigned = frozenset(allow_unsigned)
        self.refused: Counter[str] = Counter()
        self._on_refusal = on_refusal
        self._pending: str | None = None
        s = mav.signing
        s.secret_key = key.secret
        s.link_id = key.link_id
        s.sign_outgoing = sign_outgoing
        s.timestamp = max(
            s.timestamp,
            initial_timestamp if initial_timestamp is not None else mavlink_timestamp_now(),
        )
        s.allow_unsigned_callback = self._allow_unsigned
        if stream_timestamps is not None:
            s.stream_timestamps = stream_timestamps
        # decode() calls self.check_signature: wrap pymavlink's own (once, if set up again).
        self._original_check = getattr(mav, "_i2s_original_check", None) or mav.check_signature
        mav._i2s_original_check = self._original_check
        mav.check_signature = self._check_signature
        self._names = getattr(sys.modules.get(type(mav).__module__), "mavlink_map", {})
        # pymavlink logs every refused packet at INFO ("sig mismatch", "old timestamp"): a
        # flood would flood the log. RefusalLog reports them, rate-limited, instead.
        dialect_log = logging.getLogger(type(mav).__module__)
        if dialect_log.level == logging.NOTSET:
            dialect_log.setLevel(logging.WARNING)

    @property
    def refused_total(self) -> int:
        return sum(self.refused.values())

    def tick(self, unix_s: float | None = None) -> None:
        """Move our timestamp up to the clock (never back): fix 2 of the module doc."""
        now = mavlink_timestamp_now(unix_s)
        if now > self.mav.signing.timestamp:
            self.mav.signing.timestamp = now

    def disable(self) -> None:
        """Signing off: send unsigned, accept anything (SETUP_SIGNING with an all-zero key)."""
        s = self.mav.signing
        s.secret_key, s.sign_outgoing, s.allow_unsigned_callback = None, False, None

    # --- inside pymavlink's decode() ----------------------------------------------------------
    def _check_signature(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        streams = self.mav.signing.stream_timestamps
        stream = (msgbuf[-13], src_system, src_component)
        before = streams.get(stream)
        ok = bool(self._original_check(msgbuf, src_system, src_component))
        if ok:
            return True
        # pymavlink refused it: say why, and undo its early stream update (fix 1).
        t_low, t_high = self.mav.mav_sign_unpacker.unpack(msgbuf[-12:-6])
        stamp = t_low + (t_high << 32)
        # pymavlink judges a new stream's timestamp before its signature, so a wrong key
        # on an autopilot whose signing clock lags ours (ArduCopter's: 10-97 s, issue 16
        # #9) read as "stale": the signature is checked first here.
        if not self._signed_with_our_key(msgbuf):
            self._pending = "bad_signature"
        elif before is not None and stamp <= before:
            self._pending = "replay"
        elif before is None and stamp + NEW_STREAM_MAX_AGE < self.mav.signing.timestamp:
            self._pending = "stale"
        else:
            self._pending = "bad_signature"
        if before is None:
            streams.pop(stream, None)
        else:
            streams[stream] = before
        return False

    def _signed_with_our_key(self, msgbuf: bytearray) -> bool:
        """MAVLink 2's signature: the first 6 bytes of SHA-256(key + the packet up to the
        signature), as pymavlink computes it."""
        digest = hashlib.sha256(bytes(self.mav.signing.secret_key) + bytes(msgbuf[:-6])).digest()
        return hmac.compare_digest(digest[:6], bytes(msgbuf[-6:]))

    def _allow_unsigned(self, _mav: Any, msg_id: int) -> bool:
        reason, self._pending = self._pending or "unsigned", None
        if msg_id in self.allow_unsigned:
            return True
        self.refused[reason] += 1
        if self._on_refusal is not None:
            msg_type = self._names.get(msg_id)
            name = msg_type.msgname if msg_type is not None else f"msg {msg_id}"
            self._on_refusal(Refusal(reason, msg_id, name))
        return False


class RefusalLog:
    """Log refused messages at most every ``period_s`` (a flood must not flood the log too)."""

    def __init__(self, logger: logging.Logger, where: str, period_s: float = 5.0) -> None:
        self._log = logger
        self._where = where
        self._period_s = period_s
        self._pending: Counter[tuple[str, str]] = Counter()
        self._last = -float("inf")

    def __call__(self, refusal: Refusal) -> None:
        self._pending[(refusal.reason, refusal.msg_name)] += 1
        self.flush()

    def flush(self, force: bool = False) -> None:
        now = time.monotonic()
        if not self._pending or (not force and now - self._last < self._period_s):
            return
        self._last = now
        parts = ", ".join(
            f"{n} {reason} {name}" for (reason, name), n in self._pending.most_common()
        )
        self._log.warning("%s: MAVLink signing refused %s", self._where, parts)
        self._pending.clear()


#: What each refusal reason most likely means, for the user.
_REFUSAL_HINTS = {
    "bad_signature": "signed with another key: compare vehicle.signing's key with the autopilot's",
    "unsigned": "the autopilot does not sign: set its key (SETUP_SIGNING) or fly without "
    "vehicle.signing",
    "stale": "timestamps over a minute older than ours: the autopilot's signing clock lags "
    "(a few in its first second are normal)",
    "replay": "packets seen before (a replay, or two links of one vehicle)",
}


def signing_hint(refused: dict[str, int]) -> str:
    """One line on why the autopilot's messages were dropped, or "" if none were."""
    if not refused:
        return ""
    reason, n = max(refused.items(), key=lambda kv: kv[1])
    counts = ", ".join(f"{k} {v}" for k, v in sorted(refused.items(), key=lambda kv: -kv[1]))
    return f"its messages were refused for their signature ({counts}): {_REFUSAL_HINTS.get(reason, reason)}"
