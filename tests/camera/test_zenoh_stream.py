"""The ``zenoh`` camera against a real SITL simulator and real Zenoh sessions (loopback)."""

from __future__ import annotations

import asyncio
import logging
import struct

import numpy as np
import pytest

from i2s_flight.camera import CAMERAS, CameraTimeout
from i2s_flight.camera.zenoh_stream import ZenohCamera
from i2s_flight.link import keys
from i2s_flight.link.config import ZenohSettings, open_session
from i2s_flight.types import Intrinsics
from tests.camera._contract import check_camera, expect_timeout
from tests.camera._sim import CAMERA, VEHICLE, endpoint, running_sim

PORT = 17700


@pytest.fixture(scope="module")
def sim():
    with running_sim(PORT, 130) as s:
        yield s


def _camera(port: int = PORT, **kw) -> ZenohCamera:
    cam = CAMERAS.create("zenoh", vehicle=VEHICLE, camera=CAMERA, endpoint=endpoint(port), **kw)
    assert isinstance(cam, ZenohCamera)
    return cam


async def test_contract(sim) -> None:
    await check_camera(_camera())


async def test_frames_arrive_with_the_sims_K_and_rising_stamps(sim) -> None:
    spec = sim.config.camera
    async with _camera(intrinsics=spec.intrinsics) as cam:
        first = await cam.latest(timeout_s=5.0)
        got = [first]
        async for frame in cam.frames(timeout_s=1.0):
            if frame is not first:
                got.append(frame)
            if len(got) == 6:
                break
        stats = cam.stats()
    for f in got:
        assert f.intrinsics == spec.intrinsics and f.rgb.shape == (48, 64, 3)
        assert f.pose_true is not None and f.depth_m is not None  # privileged, sim only
    stamps = np.array([f.stamp_s for f in got])
    assert np.all(np.diff(stamps) > 0)
    # Sim time at 20 Hz: frames 0.05 s apart (to one 4 ms physics tick) unless one was dropped.
    gaps_s = np.diff(stamps)
    assert np.all(np.abs(gaps_s - 0.05 * np.round(gaps_s / 0.05)) <= 0.0041), gaps_s
    assert np.all(np.diff([f.index for f in got]) >= 1)
    assert stats.decode_errors == 0 and stats.read_errors == 0
    assert stats.received >= 6 and stats.age_s < 0.5


async def test_a_garbage_payload_is_counted_and_logged_not_fatal(sim, caplog) -> None:
    caplog.set_level(logging.ERROR, logger="i2s_flight.camera")
    # Another process on the network: a Zenoh client routed through the simulator.
    other = open_session(ZenohSettings(mode="client", connect=(endpoint(PORT),)))
    key = keys.camera(VEHICLE, CAMERA)
    try:
        async with _camera() as cam:
            await cam.latest(timeout_s=5.0)
            bad_magic = b"I2SX" + bytes(60)
            truncated = struct.pack("<4sBBH", b"I2SF", 1, 0, 0) + bytes(10)
            loop = asyncio.get_running_loop()
            deadline = loop.time() + 5.0
            while cam.stats().decode_errors < 2 and loop.time() < deadline:
                other.put(key, bad_magic)
                other.put(key, truncated)
                await asyncio.sleep(0.1)
            stats = cam.stats()
            assert stats.decode_errors >= 2
            assert "frame" in stats.last_error and key in stats.last_error
            # Still alive: good frames keep coming after the garbage.
            received = stats.received
            frame = await cam.latest(timeout_s=1.0)
            await asyncio.sleep(0.2)
            assert cam.stats().received > received and frame.intrinsics.width == 64
    finally:
        other.close()
    messages = [r.getMessage() for r in caplog.records if r.levelno == logging.ERROR]
    assert messages, "the first decode error must be logged"
    assert "decode error #1" in messages[0] and key in messages[0]
    assert "frame.magic" in messages[0] or "truncated" in messages[0]


async def test_frames_with_another_K_than_expected_are_rejected(sim) -> None:
    wrong = Intrinsics(fx=50.0, fy=50.0, cx=31.5, cy=23.5, width=64, height=48)
    async with _camera(intrinsics=wrong) as cam:
        message = await expect_timeout(cam, timeout_s=1.0)
        stats = cam.stats()
    assert stats.received == 0 and stats.read_errors >= 5
    assert "differ from the expected" in message  # the timeout says why


async def test_stale_when_the_simulator_stops() -> None:
    with running_sim(PORT + 1, 131) as s:
        async with _camera(PORT + 1) as cam:
            await cam.latest(timeout_s=5.0)
            assert not cam.is_stale()
            await asyncio.to_thread(s.stop)
            await asyncio.sleep(0.6)
            assert cam.is_stale() and cam.age_s() > 0.5
            assert cam.latest_nowait() is not None  # the old frame is there, but refused:
            message = await expect_timeout(cam, timeout_s=0.3)
            assert "arrived" in message and "s ago" in message
            with pytest.raises(CameraTimeout):
                async for _ in cam.frames(timeout_s=0.2):
                    pass
        # close() with the simulator gone does not raise (the with block exited cleanly).


async def test_lockstep_acknowledged_frames_are_never_skipped() -> None:
    with running_sim(PORT + 2, 132, lockstep=True, lockstep_timeout_s=2.0) as s:
        async with _camera(PORT + 2, lockstep=True) as cam:
            indices, stamps, walls = [], [], []
            loop = asyncio.get_running_loop()
            async for frame in cam.frames(timeout_s=5.0):
                indices.append(frame.index)
                stamps.append(frame.stamp_s)
                walls.append(loop.time())
                cam.done(frame)
                if len(indices) == 40:
                    break
        assert s.gate.timeouts == 0
    # Acknowledged, the simulator runs free: faster than real time (paced it would be 1x).
    speed = (stamps[-1] - stamps[-15]) / (walls[-1] - walls[-15])
    print(f"lockstep speed {speed:.1f}x")
    assert speed > 1.5
    # Once the simulator sees acks it waits for each: the tail is consecutive.
    tail = indices[-10:]
    assert tail == list(range(tail[0], tail[0] + 10)), indices


async def test_no_simulator_yet_means_a_timeout_not_a_crash() -> None:
    async with _camera(PORT + 3) as cam:  # nothing listens there
        message = await expect_timeout(cam, timeout_s=0.3)
        assert cam.is_stale() and cam.latest_nowait() is None
    assert "no frame has arrived yet" in message
