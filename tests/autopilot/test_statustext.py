"""Chunked STATUSTEXTs are one text again (i2s_flight.autopilot.statustext), and the
pymavlink backend reports the shim's chunked PX4 refusal whole."""

from __future__ import annotations

import logging

import pytest

from i2s_flight.autopilot.statustext import TextChunks

LONG = "Arming denied: Resolve system health failures first"  # 51 characters: two chunks


def test_chunks_are_joined_in_order_and_single_texts_pass() -> None:
    c = TextChunks()
    assert c.add("Preflight Fail: heading estimate not stable") == [
        "Preflight Fail: heading estimate not stable"
    ]
    assert c.add(LONG[:50], 7, 0) == []
    assert c.add(LONG[50:], 7, 1) == [LONG]
    # 100 characters: the final chunk is empty; out-of-order chunks still join in order
    text = "x" * 50 + "y" * 50
    assert c.add(text[50:], 8, 1) == [] and c.add(text[:50], 8, 0) == []
    assert c.add("", 8, 2) == [text]


def test_a_text_whose_last_chunk_is_lost_is_kept_as_far_as_it_came() -> None:
    c = TextChunks()
    assert c.add(LONG[:50], 3, 0) == []
    assert c.add("next", 4, 0) == [LONG[:50], "next"]
    assert c.add(LONG[:50], 5, 0) == []
    assert c.add("single", 0, 0) == [LONG[:50], "single"]


async def test_the_backend_reports_the_shims_chunked_refusal_whole(
    caplog: pytest.LogCaptureFixture,
) -> None:
    from i2s_flight.autopilot import open_autopilot
    from i2s_flight.autopilot.base import CommandDenied
    from sitl.sim import SimConfig, Simulator

    cfg = SimConfig(world="plain", seed=7, autopilot="px4", instance=111, camera=None,
                    zenoh_endpoint=None, speed=2.0, prearm_s=8.0)  # fmt: skip
    with Simulator(cfg) as sim:
        ap = open_autopilot("mavlink", sim.ports.api_url)
        try:
            await ap.connect(timeout_s=10.0)
            quiet = caplog.at_level(logging.INFO, logger="i2s_flight.autopilot")
            with quiet, pytest.raises(CommandDenied):
                await ap.arm(timeout_s=1.5)  # inside the pre-arm phase: refused
        finally:
            await ap.close()
    said = [r.getMessage() for r in caplog.records if r.getMessage().startswith("autopilot: ")]
    assert f"autopilot: {LONG}" in said, said
    assert "autopilot: t" not in said
