"""A faulty UDP link: an asyncio datagram proxy between the app and the shim's MAVLink port.

The shim sends its API link to ``shim_facing`` (the port the app would otherwise listen
on); the proxy forwards to the app's ``udpin`` port from ``app_facing``, and whatever the
app sends back to ``app_facing`` goes on to the shim from ``shim_facing``, so the shim
sees its usual peer. Every datagram, each way, passes :meth:`LinkFaults.fate`:

1. a full cut drops everything;
2. loss drops it with probability ``loss_p``;
3. reordering holds it back ``reorder_delay_s`` (uniform in a range) with probability
   ``reorder_p``, so later datagrams overtake it;
4. duplication sends it twice with probability ``duplicate_p``.

Datagrams from anyone but the two ends are dropped and counted as ``foreign``. The random
draws come from one seeded generator, so a given sequence of datagrams meets
the same fates. Counters per direction are in :attr:`UdpFaultProxy.stats`.
"""

from __future__ import annotations

import asyncio
import logging
from collections import Counter
from dataclasses import dataclass, field
from typing import Any, cast

import numpy as np

log = logging.getLogger(__name__)

Addr = tuple[str, int]
DIRECTIONS = ("to_app", "to_shim")


@dataclass
class LinkFaults:
    """What the link does to a datagram now (changed while it runs)."""

    cut: bool = False
    loss_p: float = 0.0
    reorder_p: float = 0.0
    reorder_delay_s: tuple[float, float] = (0.005, 0.05)
    duplicate_p: float = 0.0

    def __post_init__(self) -> None:
        self.set()

    def set(
        self,
        *,
        cut: bool | None = None,
        loss_p: float | None = None,
        reorder_p: float | None = None,
        reorder_delay_s: tuple[float, float] | None = None,
        duplicate_p: float | None = None,
    ) -> None:
        """Change some fields (each checked: probabilities in [0, 1], delays 0 <= lo <= hi)."""
        for name, value in (
            ("loss_p", loss_p),
            ("reorder_p", reorder_p),
            ("duplicate_p", duplicate_p),
        ):
            if value is not None:
                setattr(self, name, float(value))
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ValueError(f"LinkFaults.{name}: expected a probability in [0, 1], got {v!r}")
        if reorder_delay_s is not None:
            self.reorder_delay_s = (float(reorder_delay_s[0]), float(reorder_delay_s[1]))
        lo, hi = self.reorder_delay_s
        if not 0.0 <= lo <= hi:
            raise ValueError(
                f"LinkFaults.reorder_delay_s: expected 0 <= low <= high seconds, got {self.reorder_delay_s!r}"
            )
        if cut is not None:
            self.cut = bool(cut)

    def clear(self) -> None:
        self.set(cut=False, loss_p=0.0, reorder_p=0.0, duplicate_p=0.0)

    def fate(self, rng: np.random.Generator) -> tuple[str, float]:
        """("cut" | "lost" | "delayed" | "duplicated" | "passed", delay_s)."""
        if self.cut:
            return "cut", 0.0
        u = rng.random(3)
        if u[0] < self.loss_p:
            return "lost", 0.0
        if u[1] < self.reorder_p:
            return "delayed", float(rng.uniform(*self.reorder_delay_s))
        if u[2] < self.duplicate_p:
            return "duplicated", 0.0
        return "passed", 0.0


class _Side(asyncio.DatagramProtocol):
    def __init__(self, on_datagram: Any) -> None:
        self.on_datagram = on_datagram
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: Addr) -> None:
        self.on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        # ECONNREFUSED from an ICMP port-unreachable (the app or the shim not there yet).
        log.debug("proxy socket error: %s", exc)


@dataclass
class UdpFaultProxy:
    """``shim_facing``: (host, port) the shim sends to (bind); ``shim_addr``: where the shim
    listens (its api_local); ``app_facing``: (host, port) to bind towards the app;
    ``app_addr``: the app's udpin address. Use as ``async with`` or call start/close."""

    shim_facing: Addr
    shim_addr: Addr
    app_facing: Addr
    app_addr: Addr
    seed: int = 0
    faults: LinkFaults = field(default_factory=LinkFaults)
    stats: dict[str, Counter[str]] = field(
        default_factory=lambda: {d: Counter() for d in DIRECTIONS}
    )

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng([self.seed, 7])
        self._shim_side: _Side | None = None
        self._app_side: _Side | None = None
        self._pending: set[asyncio.TimerHandle] = set()

    async def start(self) -> UdpFaultProxy:
        loop = asyncio.get_running_loop()
        try:
            _, self._shim_side = await loop.create_datagram_endpoint(
                lambda: _Side(lambda d, a: self._forward("to_app", d, a)),
                local_addr=self.shim_facing,
            )
            _, self._app_side = await loop.create_datagram_endpoint(
                lambda: _Side(lambda d, a: self._forward("to_shim", d, a)),
                local_addr=self.app_facing,
            )
        except OSError as e:
            await self.close()
            raise OSError(
                e.errno,
                f"UdpFaultProxy: cannot bind {self.shim_facing} / {self.app_facing}: {e.strerror}",
            ) from e
        return self

    @property
    def held_back(self) -> int:
        """Datagrams delayed for reordering and not yet released."""
        return len(self._pending)

    async def close(self) -> None:
        for handle in self._pending:
            handle.cancel()
        self._pending.clear()
        for side in (self._shim_side, self._app_side):
            if side is not None and side.transport is not None:
                side.transport.close()
        self._shim_side = self._app_side = None

    async def __aenter__(self) -> UdpFaultProxy:
        return await self.start()

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    def _forward(self, direction: str, data: bytes, addr: Addr) -> None:
        stats = self.stats[direction]
        # Only our two ends: other simulators' links can land on these ports (PX4's port
        # numbering overlaps between instances: gcs_remote(i) == api_remote(i + 10)).
        if addr[:2] != (self.shim_addr if direction == "to_app" else self.app_addr):
            stats["foreign"] += 1
            return
        stats["received"] += 1
        fate, delay_s = self.faults.fate(self._rng)
        stats[fate] += 1
        if fate in ("cut", "lost"):
            return
        if fate == "delayed":
            loop = asyncio.get_running_loop()
            handle: asyncio.TimerHandle | None = None

            def release() -> None:
                assert handle is not None
                self._pending.discard(handle)
                self._send(direction, data)

            handle = loop.call_later(delay_s, release)
            self._pending.add(handle)
            return
        self._send(direction, data)
        if fate == "duplicated":
            self._send(direction, data)

    def _send(self, direction: str, data: bytes) -> None:
        # to_app leaves from the app-facing socket (the app answers there); to_shim from
        # the shim-facing one (the shim sees its default peer).
        side, target = (
            (self._app_side, self.app_addr)
            if direction == "to_app"
            else (self._shim_side, self.shim_addr)
        )
        if side is None or side.transport is None:
            return
        side.transport.sendto(data, target)
        self.stats[direction]["sent"] += 1
