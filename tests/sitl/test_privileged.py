"""``sitl --no-privileged``: a camera and MAVLink only, as a real vehicle gives. Frames come
without the true pose or depth, and the render, world and true-state outputs are gone
(real simulator, real Zenoh sessions on loopback)."""

from __future__ import annotations

import time

from i2s_flight.link import keys
from i2s_flight.link.codec import decode_frame
from i2s_flight.link.config import ZenohSettings, open_session
from tests.camera._sim import CAMERA, VEHICLE, endpoint, running_sim


def _outputs(port: int) -> tuple[list, bool, bool]:
    """(frames received in 2 s, whether the world and the render queries were answered)."""
    session = open_session(ZenohSettings.client(endpoint(port)))
    frames: list = []
    states: list = []
    try:
        subs = [
            session.declare_subscriber(
                keys.camera(VEHICLE, CAMERA),
                lambda s: frames.append(decode_frame(s.payload.to_bytes())),
            ),
            session.declare_subscriber(keys.state_true(VEHICLE), lambda s: states.append(s)),
        ]
        deadline = time.monotonic() + 10.0
        while len(frames) < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        world = any(r.ok is not None for r in session.get(keys.world_info(VEHICLE), timeout=1.0))
        for sub in subs:
            sub.undeclare()
    finally:
        session.close()
    return frames, world, bool(states)


def test_without_privileged_outputs_the_frames_carry_no_truth_and_nothing_else_answers() -> None:
    with running_sim(17790, 146, world="door", seed=1_000_000, privileged=False):
        frames, world, states = _outputs(17790)
    assert len(frames) >= 3
    assert all(f.pose_true is None and f.depth_m is None for f in frames)
    assert all(f.intrinsics is not None for f in frames)  # what a real camera has
    assert not world and not states


def test_with_them_the_same_scene_serves_the_truth() -> None:
    with running_sim(17791, 147, world="door", seed=1_000_000):
        frames, world, states = _outputs(17791)
    assert frames and all(f.pose_true is not None for f in frames)
    assert world and states
