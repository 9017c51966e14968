"""Deterministic lockstep in the shim: sim time stands still until a frame is acknowledged,
the frame's state goes out on MAVLink at the frame's stamp, and a waiting frame is sent
again for a client that subscribed late. Real Zenoh, real UDP."""

from __future__ import annotations

import threading
import time

import pytest

from i2s_flight.link import keys
from i2s_flight.link.codec import decode_frame
from i2s_flight.link.config import ZenohSettings, open_session
from sitl.camera import CameraSpec
from sitl.sim import RESEND_S, SimConfig, Simulator
from tests.sitl._mav_client import MavClient

# MAVLink instances 240-244, Zenoh ports 18400-18409 belong to this file.


def test_time_moves_only_on_acks_and_each_frame_comes_with_its_state() -> None:
    endpoint = "tcp/127.0.0.1:18400"
    sim = Simulator(
        SimConfig(
            world="plain",
            seed=0,
            instance=240,
            camera=CameraSpec(width=32, height=32),
            zenoh_endpoint=endpoint,
            deterministic=True,
        )
    )
    assert sim.config.lockstep  # deterministic implies lockstep
    client = open_session(ZenohSettings(mode="client", connect=(endpoint,)))
    frames: list = []
    got = threading.Condition()

    def on_frame(sample) -> None:  # type: ignore[no-untyped-def]
        with got:
            frames.append(decode_frame(sample.payload.to_bytes()))
            got.notify_all()

    sub = client.declare_subscriber(keys.camera("uav0", "front"), on_frame)
    ack = client.declare_publisher(keys.lockstep_ack("uav0"))
    stamps_ms: set[int] = set()
    mav = MavClient(sim.ports.api_remote)
    try:
        sim.start()
        # Nobody acknowledges: the first frame is sent again and time stands still.
        time.sleep(3 * RESEND_S + 0.3)
        t_waiting = sim.t_s
        time.sleep(0.3)
        assert sim.t_s == t_waiting
        first = [f for f in frames if f.index == 0]
        assert len(first) >= 2, [f.index for f in frames]  # subscribed late, still served
        assert {f.index for f in frames} == {0}
        assert first[0].stamp_s == pytest.approx(t_waiting)
        stamps_ms |= _position_stamps_ms(mav, 3.0)
        assert int(first[0].stamp_s * 1000) in stamps_ms
        # Each ack moves time by exactly one camera period, to the next frame.
        for k in range(5):
            ack.put(str(k).encode())
            with got:
                assert got.wait_for(lambda k=k: any(f.index == k + 1 for f in frames), 5.0)
            time.sleep(0.2)
            nxt = next(f for f in frames if f.index == k + 1)
            assert sim.frame_index == k + 1
            assert sim.t_s == pytest.approx(nxt.stamp_s)
        assert sim.gate.timeouts == 0
        # The state of every frame went out at that frame's stamp (ms, truncated).
        stamps_ms |= _position_stamps_ms(mav, 2.0)
        for f in frames:
            assert int(f.stamp_s * 1000) in stamps_ms, (f.index, f.stamp_s)
    finally:
        mav.close()
        sub.undeclare()
        ack.undeclare()
        client.close()
        sim.stop()


def _position_stamps_ms(mav: MavClient, for_s: float) -> set[int]:
    """time_boot_ms of every LOCAL_POSITION_NED that arrives within ``for_s``."""
    stamps: set[int] = set()
    deadline = time.monotonic() + for_s
    while time.monotonic() < deadline:
        try:
            stamps.add(mav.recv("LOCAL_POSITION_NED", timeout_s=0.3).time_boot_ms)
        except TimeoutError:
            continue
    return stamps


def test_deterministic_needs_the_camera_on_zenoh() -> None:
    with pytest.raises(ValueError, match="SimConfig.deterministic: needs the camera on Zenoh"):
        SimConfig(camera=None, zenoh_endpoint=None, deterministic=True)
