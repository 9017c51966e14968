"""The fault proxy on real loopback UDP: loss, reordering and duplication come at the rates
asked for, a cut stops both ways, and the fates are seeded. UDP ports 19580-19599."""

from __future__ import annotations

import asyncio
import time

import numpy as np
import pytest

from soak.proxy import LinkFaults, UdpFaultProxy
from soak.rig import free_udp_port

N = 2000


class Peer(asyncio.DatagramProtocol):
    """A bound UDP socket that records (arrival, sequence number) of what it receives."""

    def __init__(self) -> None:
        self.got: list[tuple[float, int]] = []
        self.transport: asyncio.DatagramTransport | None = None

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        self.transport = transport  # type: ignore[assignment]

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.got.append((time.monotonic(), int.from_bytes(data[:4], "little")))

    @property
    def seqs(self) -> list[int]:
        return [s for _, s in self.got]


async def _rig() -> tuple[UdpFaultProxy, Peer, Peer]:
    ports: set[int] = set()
    for _ in range(4):
        ports.add(free_udp_port(19580, 19600, taken=ports))
    shim_port, shim_facing, app_facing, app_port = sorted(ports)
    loop = asyncio.get_running_loop()
    _, shim = await loop.create_datagram_endpoint(Peer, local_addr=("127.0.0.1", shim_port))
    _, app = await loop.create_datagram_endpoint(Peer, local_addr=("127.0.0.1", app_port))
    proxy = UdpFaultProxy(
        shim_facing=("127.0.0.1", shim_facing),
        shim_addr=("127.0.0.1", shim_port),
        app_facing=("127.0.0.1", app_facing),
        app_addr=("127.0.0.1", app_port),
        seed=5,
    )
    await proxy.start()
    return proxy, shim, app


async def _send(src: Peer, dst: tuple[str, int], n: int, every: int = 20) -> None:
    """``n`` numbered datagrams, pausing ~1 ms every ``every`` so the socket buffers hold."""
    assert src.transport is not None
    for k in range(n):
        src.transport.sendto(k.to_bytes(4, "little") + b"x" * 60, dst)
        if k % every == every - 1:
            await asyncio.sleep(0.001)


async def _settle(proxy: UdpFaultProxy, *peers: Peer, quiet_s: float = 0.3) -> None:
    """Until nothing is held back in the proxy and nothing arrived for ``quiet_s``."""
    last = -1
    while True:
        await asyncio.sleep(quiet_s)
        total = sum(len(p.got) for p in peers)
        if total == last and not proxy.held_back:
            return
        last = total


def _close(proxy: UdpFaultProxy, *peers: Peer) -> None:
    for p in peers:
        if p.transport is not None:
            p.transport.close()


async def test_loss_drops_the_asked_fraction_both_ways() -> None:
    proxy, shim, app = await _rig()
    try:
        proxy.faults.set(loss_p=0.2)
        await _send(shim, proxy.shim_facing, N)
        await _send(app, proxy.app_facing, N)
        await _settle(proxy, shim, app)
    finally:
        await proxy.close()
        _close(proxy, shim, app)
    for peer, direction in ((app, "to_app"), (shim, "to_shim")):
        stats = proxy.stats[direction]
        assert stats["received"] == N
        assert stats["lost"] + stats["passed"] == N
        assert len(peer.got) == stats["sent"] == stats["passed"]  # loopback loses nothing itself
        # 4 sigma of a binomial(2000, 0.2): 0.036
        assert abs(stats["lost"] / N - 0.2) < 0.036, stats
        assert peer.seqs == sorted(peer.seqs)  # loss alone keeps the order


async def test_reordering_lets_later_datagrams_overtake_and_loses_none() -> None:
    proxy, shim, app = await _rig()
    try:
        proxy.faults.set(reorder_p=0.3, reorder_delay_s=(0.01, 0.03))
        await _send(shim, proxy.shim_facing, N, every=2)  # ~2 per ms: a delay is overtaken
        await _settle(proxy, app)
    finally:
        await proxy.close()
        _close(proxy, shim, app)
    stats = proxy.stats["to_app"]
    assert sorted(app.seqs) == list(range(N)), "reordering must not lose or duplicate"
    assert abs(stats["delayed"] / N - 0.3) < 0.045, stats
    running_max, overtaken = -1, 0
    for s in app.seqs:
        overtaken += s < running_max
        running_max = max(running_max, s)
    # Nearly every delayed datagram arrives after a later one.
    assert overtaken >= 0.8 * stats["delayed"], (overtaken, stats)


async def test_duplication_and_a_cut() -> None:
    proxy, shim, app = await _rig()
    try:
        proxy.faults.set(duplicate_p=0.1)
        await _send(shim, proxy.shim_facing, N)
        await _settle(proxy, app)
        dup = proxy.stats["to_app"]["duplicated"]
        assert len(app.got) == N + dup
        assert abs(dup / N - 0.1) < 0.027
        assert len(set(app.seqs)) == N

        proxy.faults.set(duplicate_p=0.0, cut=True)
        before_app, before_shim = len(app.got), len(shim.got)
        await _send(shim, proxy.shim_facing, 200)
        await _send(app, proxy.app_facing, 200)
        await _settle(proxy, shim, app, quiet_s=0.2)
        assert (len(app.got), len(shim.got)) == (before_app, before_shim), "a cut lets nothing by"
        assert proxy.stats["to_app"]["cut"] == proxy.stats["to_shim"]["cut"] == 200

        proxy.faults.clear()
        await _send(app, proxy.app_facing, 100)
        await _settle(proxy, shim, quiet_s=0.2)
        assert len(shim.got) == before_shim + 100, "the link comes back after the cut"
    finally:
        await proxy.close()
        _close(proxy, shim, app)


def test_fates_are_seeded_and_bad_settings_name_the_field() -> None:
    faults = LinkFaults(loss_p=0.1, reorder_p=0.2, duplicate_p=0.1)
    rng1, rng2 = np.random.default_rng(3), np.random.default_rng(3)
    seq1 = [faults.fate(rng1) for _ in range(500)]
    seq2 = [faults.fate(rng2) for _ in range(500)]
    assert seq1 == seq2
    assert {f for f, _ in seq1} == {"lost", "delayed", "duplicated", "passed"}
    with pytest.raises(ValueError, match="loss_p"):
        LinkFaults(loss_p=1.5)
    with pytest.raises(ValueError, match="reorder_delay_s"):
        faults.set(reorder_delay_s=(0.05, 0.01))


async def test_datagrams_from_anyone_but_the_two_ends_are_dropped() -> None:
    # Another simulator's GCS link can land on the shim-facing port (PX4's port numbering
    # overlaps between instances): the app must never see it.
    proxy, shim, app = await _rig()
    loop = asyncio.get_running_loop()
    _, stranger = await loop.create_datagram_endpoint(Peer, local_addr=("127.0.0.1", 0))
    try:
        await _send(stranger, proxy.shim_facing, 50)
        await _send(stranger, proxy.app_facing, 50)
        await _send(shim, proxy.shim_facing, 50)
        await _settle(proxy, shim, app, quiet_s=0.2)
    finally:
        await proxy.close()
        _close(proxy, shim, app, stranger)
    assert len(app.got) == 50 and not shim.got
    assert proxy.stats["to_app"]["foreign"] == proxy.stats["to_shim"]["foreign"] == 50
