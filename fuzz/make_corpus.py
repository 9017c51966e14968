"""Write the seed corpora (``tests/fuzz/corpus/<target>/seed-*``) with the project's own
encoders: ``python -m fuzz.make_corpus``. Deterministic: running it again rewrites the
same files. Crash files (``crash-*``) are left alone.

- ``mission``: the shipped missions, and a few small ones.
- ``mavlink_shim``: what a ground station or MAVSDK sends (arm, offboard, setpoints,
  parameters, mode changes, missions, pings), as pymavlink packs it.
- ``mavlink_app``: what the shim sends, captured from a real shim on loopback UDP
  (heartbeats and telemetry, armed and flying, COMMAND_ACK, PARAM_VALUE).
- ``link_codec``: frames (with a pose, with depth), poses, twists in each frame, the arm
  agent's state JSON, gripper, reset and ack payloads.
- ``foresight``: imagine requests (options, aux views), subgoal and error replies.
"""

from __future__ import annotations

import hashlib
import os
import time
from collections.abc import Iterable
from pathlib import Path

import numpy as np

os.environ.setdefault("MAVLINK20", "1")

from fuzz import mavlink_app, mavlink_shim  # noqa: E402
from fuzz.mavframe import structured  # noqa: E402
from fuzz.targets import TARGETS  # noqa: E402
from i2s_flight.foresight.base import Observation, Subgoal  # noqa: E402
from i2s_flight.foresight.protocol import (  # noqa: E402
    ImagineRequest,
    encode_error,
    encode_reply,
    encode_request,
)
from i2s_flight.frames import make_transform  # noqa: E402
from i2s_flight.link.codec import encode_frame, encode_json, encode_pose, encode_twist  # noqa: E402
from i2s_flight.types import Frame, Intrinsics, Pose  # noqa: E402
from mission_skills.schema import MISSIONS_DIR  # noqa: E402

NAN = float("nan")


def _write(target: str, items: Iterable[tuple[str, bytes]]) -> int:
    folder = TARGETS[target].corpus
    folder.mkdir(parents=True, exist_ok=True)
    for old in folder.glob("seed-*"):
        old.unlink()
    n = 0
    for name, data in items:
        (folder / f"seed-{name}").write_bytes(data)
        n += 1
    return n


def missions() -> Iterable[tuple[str, bytes]]:
    for path in sorted(MISSIONS_DIR.glob("*.yaml")):
        yield path.stem, path.read_bytes()
    yield "minimal", b"name: m\nsteps:\n  - skill: takeoff\n  - skill: land\n"
    yield (
        "goto_yaw",
        (
            b"name: g\nvehicle: {connection: 'udpin://0.0.0.0:14540'}\nsteps:\n"
            b"  - {skill: takeoff, alt_m: 1.5}\n  - {skill: goto, north_m: 1, speed_m_s: 0.4}\n"
            b"  - {skill: yaw, angle_deg: 90}\n  - {skill: hold, duration_s: 1}\n  - {skill: rtl}\n"
        ),
    )
    yield (
        "anchors",
        b"name: a\nd: &d {skill: hold, duration_s: 1}\nsteps: [{skill: takeoff}, *d, {skill: land}]\n",
    )


def _mav(sysid: int = 255, compid: int = 190):  # type: ignore[no-untyped-def]
    return mavlink_shim.MAVLINK.MAVLink(None, srcSystem=sysid, srcComponent=compid)


def shim_inputs() -> Iterable[tuple[str, bytes]]:
    """Each sequence twice: as packed (raw) and as structured chunks (fuzz.mavframe)."""
    for name, data in _shim_raw():
        yield name, data
        chunks = []
        for chunk, to_gcs in mavlink_shim.split(data):
            msgs = mavlink_shim.MAVLINK.MAVLink(None).parse_buffer(chunk) or []
            chunks += [(structured(mavlink_shim.TYPES, m, _mav()), to_gcs) for m in msgs]
        yield f"{name}_structured", mavlink_shim.pack(chunks)


def _shim_raw() -> Iterable[tuple[str, bytes]]:
    mav = _mav()

    def p(msg) -> bytes:  # type: ignore[no-untyped-def]
        return bytes(msg.pack(mav))

    hb = p(mav.heartbeat_encode(6, 8, 0, 0, 4))
    vel = p(
        mav.set_position_target_local_ned_encode(
            0, 1, 1, 8, 0x5C7, 0, 0, 0, 0.5, 0, 0, 0, 0, 0, 0, 0.1
        )
    )
    pos = p(
        mav.set_position_target_local_ned_encode(
            0, 1, 1, 1, 0xDF8, 1, 2, -1.5, 0, 0, 0, 0, 0, 0, 0.3, 0
        )
    )
    arm = p(mav.command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
    offboard = p(mav.command_long_encode(1, 1, 176, 0, 1, 6, 0, 0, 0, 0, 0))
    takeoff = p(mav.command_long_encode(1, 1, 22, 0, NAN, 0, 0, NAN, NAN, NAN, NAN))
    yield "offboard_velocity", mavlink_shim.pack([hb, vel, vel, arm, offboard, vel, vel, vel])
    yield "offboard_position", mavlink_shim.pack([vel, arm, offboard, pos, pos])
    yield (
        "takeoff_land",
        mavlink_shim.pack(
            [arm, takeoff, p(mav.command_long_encode(1, 1, 21, 0, 0, 0, 0, NAN, NAN, NAN, NAN))]
        ),
    )
    yield (
        "attitude",
        mavlink_shim.pack(
            [
                arm,
                offboard,
                p(mav.set_attitude_target_encode(0, 1, 1, 7, [1, 0, 0, 0], 0, 0, 0, 0.6)),
                p(mav.set_attitude_target_encode(0, 1, 1, 128, [1, 0, 0, 0], 0.1, 0, 0.2, 0.5)),
            ]
        ),
    )
    yield (
        "params",
        mavlink_shim.pack(
            [
                p(mav.param_request_list_encode(1, 1)),
                p(mav.param_request_read_encode(1, 1, b"MIS_TAKEOFF_ALT", -1)),
                p(mav.param_request_read_encode(1, 1, b"", 3)),
                p(mav.param_set_encode(1, 1, b"MIS_TAKEOFF_ALT", 1.5, 9)),
            ]
        ),
    )
    yield (
        "modes_and_streams",
        mavlink_shim.pack(
            [
                p(mav.set_mode_encode(1, 1, 4 << 16 | 3 << 24)),
                p(mav.command_long_encode(1, 1, 511, 0, 32, 20000, 0, 0, 0, 0, 0)),
                p(mav.command_long_encode(1, 1, 510, 0, 32, 0, 0, 0, 0, 0, 0)),
                p(mav.command_long_encode(1, 1, 512, 0, 242, 0, 0, 0, 0, 0, 0)),
                p(mav.command_long_encode(1, 1, 520, 0, 1, 0, 0, 0, 0, 0, 0)),
                (
                    p(
                        mav.command_int_encode(
                            1, 1, 6, 192, 0, 0, -1, 0, 0, NAN, 473977420, 85455940, 490
                        )
                    ),
                    True,
                ),
            ]
        ),
    )
    yield (
        "missions_ping",
        mavlink_shim.pack(
            [
                p(mav.mission_request_list_encode(1, 1, 0)),
                p(mav.mission_clear_all_encode(1, 1, 0)),
                p(mav.mission_count_encode(1, 1, 3, 0)),
                (p(mav.ping_encode(123456, 7, 0, 0)), True),
            ]
        ),
    )


def app_inputs() -> Iterable[tuple[str, bytes]]:
    """Real packets: a shim on loopback, armed and in offboard, captured for ~1 s of sim time."""
    seed = dict(shim_inputs())["offboard_velocity"]
    captured: list[bytes] = []
    with mavlink_shim.ShimHarness(instance=mavlink_shim.INSTANCE + 1) as h:
        for payload, to_gcs in mavlink_shim.split(seed):
            h.send(payload, to_gcs)
        h.sock.setblocking(True)
        h.sock.settimeout(0.2)
        deadline = time.monotonic() + 5.0
        while len(captured) < 400 and time.monotonic() < deadline:
            h._tick()
            h.sock.setblocking(False)
            while True:
                try:
                    captured.append(h.sock.recv(65535))
                except BlockingIOError:
                    break
    by_type: dict[str, list[bytes]] = {}
    parser = mavlink_shim.MAVLINK.MAVLink(None)
    for d in captured:
        for m in parser.parse_buffer(d) or []:
            by_type.setdefault(m.get_type(), []).append(d)
    first_hb = by_type["HEARTBEAT"][0]
    yield "telemetry_stream", mavlink_shim.pack(captured[:40])
    for kind, datagrams in sorted(by_type.items()):
        yield kind.lower(), mavlink_shim.pack([first_hb, datagrams[-1]])
    # Structured: the handled types only, so that mutations keep a valid CRC.
    mav = _mav(1, 1)
    msgs = [m for d in captured[:60] for m in parser.parse_buffer(d) or []]
    handled = [m for m in msgs if m.get_type() in mavlink_app.TYPES]
    yield (
        "telemetry_structured",
        mavlink_shim.pack([structured(mavlink_app.TYPES, m, mav) for m in handled[:40]]),
    )
    yield (
        "acks",
        mavlink_shim.pack(
            [first_hb]
            + [
                bytes(m.pack(mav))
                for m in (
                    mav.command_ack_encode(400, 0, 0, 0, 245, 190),
                    mav.command_ack_encode(176, 4, 0, 0, 245, 190),
                    mav.param_value_encode(b"MIS_TAKEOFF_ALT", 2.5, 9, 100, 7),
                    mav.statustext_encode(4, b"Takeoff detected", 0, 0),
                )
            ]
        ),
    )


def _frame(w: int, h: int, pose: bool = False, depth: bool = False) -> Frame:
    rng = np.random.default_rng(w * 31 + h)
    return Frame(
        rgb=rng.integers(0, 256, (h, w, 3), dtype=np.uint8),
        stamp_s=12.5,
        intrinsics=Intrinsics.from_fov(w, h, 60.0),
        index=42,
        pose_true=Pose(np.array([1.0, -2.0, -1.2]), np.array([0.9, 0.1, 0.0, 0.42]))
        if pose
        else None,
        depth_m=np.full((h, w), 1.5, dtype=np.float32) if depth else None,
    )


def codec_inputs() -> Iterable[tuple[str, bytes]]:
    yield "frame", encode_frame(_frame(4, 3))
    yield "frame_pose", encode_frame(_frame(3, 2, pose=True))
    yield "frame_depth", encode_frame(_frame(2, 2, depth=True))
    yield (
        "pose",
        encode_pose(
            Pose(np.array([0.4, 0.0, 0.3]), np.array([0.0, 1.0, 0.0, 0.0]), "base", "cam_wrist")
        ),
    )
    for frame in ("camera", "tool", "base"):
        yield (
            f"twist_{frame}",
            encode_twist([0.01, -0.02, 0.05], [0.0, 0.1, -0.2], seq=7, stamp_s=3.25, frame=frame),
        )
    T = make_transform(np.diag([1.0, -1.0, -1.0]), np.array([0.4, 0.0, 0.4]))
    yield (
        "arm_state",
        encode_json(
            {
                "t_s": 1.5,
                "frame_index": 15,
                "arm": "xarm_sim",
                "q_rad": [0.0, -0.5, -0.6, 0.0, 1.1, 0.0],
                "T_base_cam": [float(x) for x in T.reshape(-1)],
                "gripper_closed": False,
                "stopped": False,
                "safety": ["max_linear"],
                "cmd_seq": 14,
                "rejected": {},
                "tick_ms": 3.5,
                "arm_error": None,
            }
        ),
    )
    yield "gripper", encode_json({"closed": True})
    yield "reset", encode_json({"task": "red_cube", "seed": 3})
    yield "ack", encode_json({"index": 15})
    yield "ack_bare", b"15"


def foresight_inputs() -> Iterable[tuple[str, bytes]]:
    obs = Observation(_frame(4, 4), (_frame(3, 3),))
    yield (
        "request",
        encode_request(ImagineRequest(9, obs, "cross the door", steps=20, seed=1, timeout_s=5.0)),
    )
    yield (
        "request_plain",
        encode_request(ImagineRequest(1, Observation(_frame(2, 2)), "reach the red cube")),
    )
    sub = Subgoal(
        rgb=_frame(3, 2).rgb, stamp_s=12.5, source="oracle", info={"step": 2, "done": False}
    )
    yield "reply", encode_reply(9, sub)
    yield "error", encode_error(9, "busy", "2 requests are already being served or waiting")


SOURCES = {
    "mission": missions,
    "mavlink_shim": shim_inputs,
    "mavlink_app": app_inputs,
    "link_codec": codec_inputs,
    "foresight": foresight_inputs,
}


def main() -> None:
    for target, make in SOURCES.items():
        n = _write(target, make())
        files = sorted(TARGETS[target].corpus.glob("seed-*"))
        digest = hashlib.sha1(b"".join(f.read_bytes() for f in files)).hexdigest()[:10]
        print(
            f"{target}: {n} seed files in {Path(TARGETS[target].corpus).relative_to(Path.cwd())} ({digest})"
        )


if __name__ == "__main__":
    main()
