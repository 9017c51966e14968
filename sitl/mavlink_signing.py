"""The endpoint's MAVLink 2 signing (as PX4 with a key on its SD card): every link signs
what it sends and refuses what is unsigned, badly signed or replayed
(:class:`~i2s_flight.autopilot.signing.SignedLink`, one timestamp table for both links);
SETUP_SIGNING sets, changes or clears the key only where allowed and never while armed.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from i2s_flight.autopilot.signing import (
    Refusal,
    RefusalLog,
    SignedLink,
    SigningKey,
    SigningKeyError,
    write_key_file,
)
from sitl.commander import Severity
from sitl.mavlink_core import EndpointCore, log
from sitl.mavlink_link import Addr, Link


class SigningMixin(EndpointCore):
    """Signing of :class:`~sitl.mavlink_px4.MavlinkEndpoint` (state set in its ``__init__``)."""

    signing_key: SigningKey | None
    _allow_setup_signing: bool
    _key_store: Path | None
    _signing_streams: dict[tuple[int, int, int], int]
    _refusal_log: RefusalLog

    def configure_signing(
        self,
        key: SigningKey | None,
        *,
        allow_setup_signing: bool = False,
        key_store: Path | None = None,
    ) -> None:
        """Sign and check with ``key`` (None: signing off). ``allow_setup_signing``: obey
        SETUP_SIGNING; a key it sets is written to ``key_store`` (0600) if given."""
        self._allow_setup_signing = allow_setup_signing
        self._key_store = key_store
        self._set_key(key)

    def _set_key(self, key: SigningKey | None) -> None:
        self.signing_key = key
        for link_id, link in enumerate(self.links):
            if key is None:
                if link.signing is not None:
                    link.signing.disable()
                link.signing = None
                continue
            link.signing = SignedLink(
                link.mav,
                key.with_link_id(link_id),
                stream_timestamps=self._signing_streams,
                on_refusal=self._on_refusal,
            )
        if key is not None:
            log.info("MAVLink signing on: key %s (%s)", key.fingerprint, key.source)

    def _on_refusal(self, refusal: Refusal) -> None:
        self.stats["signing_refused"] += 1
        self.stats[f"signing_refused_{refusal.reason}"] += 1
        self._refusal_log(refusal)

    def _on_setup_signing(self, link: Link, addr: Addr, m: Any) -> None:
        if not self._for_us(m):
            return
        if not self._allow_setup_signing:
            self.stats["setup_signing_ignored"] += 1  # PX4: ignored on every link but USB
            log.warning("SETUP_SIGNING from %s ignored (not allowed: --allow-setup-signing)", addr)
            return
        if self.commander.armed:
            self.stats["setup_signing_ignored"] += 1
            self.send_status_text(Severity.WARNING, "Signing: key not changed while armed")
            return
        secret = bytes(m.secret_key)
        if not any(secret) and m.initial_timestamp == 0:
            self._set_key(None)
            self.stats["setup_signing_disabled"] += 1
            self.send_status_text(Severity.INFO, "Signing: disabled")
            return
        src = f"SETUP_SIGNING from {m.get_srcSystem()}/{m.get_srcComponent()}"
        try:
            key = SigningKey(secret, src)
            if self._key_store is not None:
                write_key_file(self._key_store, secret, overwrite=True)
        except SigningKeyError as e:
            self.stats["setup_signing_ignored"] += 1
            self.send_status_text(Severity.WARNING, f"Signing: {e}")
            return
        self._set_key(key)
        for other in self.links:  # the sender's initial timestamp, if ahead of our clock
            other.mav.signing.timestamp = max(other.mav.signing.timestamp, int(m.initial_timestamp))
        self.stats["setup_signing_set"] += 1
        self.send_status_text(Severity.INFO, f"Signing: key {key.fingerprint} set")
