"""The foresight service and the ``remote`` backend through real Zenoh on loopback.

1. The payload codec: round trips, every limit refused with the field named, and random
   corruption only ever raising PayloadError.
2. The service answers a rendered frame with a subgoal of the frame's size (a tiny ip2p
   model when torch and diffusers are installed, else final-image).
3. Malformed requests get a ``malformed`` error reply; the service keeps answering.
4. Busy, expired, failing backends: error replies, never a crash.
5. The ``remote`` backend times out when nobody serves, and gets answers again once the
   service is back (re-opening its session).
6. ``i2s-flight foresight serve`` serves a backend by name, over TLS too, and stops cleanly
   on SIGTERM.

Zenoh TCP ports 17600-17629.
"""

from __future__ import annotations

import asyncio
import re
import struct
import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from i2s_flight.foresight import (
    FORESIGHTS,
    Foresight,
    ForesightError,
    ForesightTimeout,
    Observation,
    Subgoal,
    make_foresight,
)
from i2s_flight.foresight.protocol import (
    BUSY,
    EXPIRED,
    FAILED,
    MALFORMED,
    MAX_PROMPT_BYTES,
    REQUEST_MAGIC,
    ErrorReply,
    ImagineReply,
    ImagineRequest,
    decode_reply,
    decode_request,
    encode_error,
    encode_reply,
    encode_request,
)
from i2s_flight.foresight.remote import RemoteForesight
from i2s_flight.link.codec import PayloadError, encode_frame
from i2s_flight.link.config import ZenohSettings, open_session
from i2s_flight.types import Frame, Intrinsics
from tests.foresight._service import (
    ScriptedForesight,
    ask,
    endpoint,
    raw_client,
    serving,
    tiny_model_dir,
)

PROMPT = "cross the door"


# ---------------------------------------------------------------------------- helpers


@pytest.fixture(scope="module")
def rendered() -> Frame:
    """The door world's view from the spawn, 64x48, as the SITL camera renders it (with
    the privileged pose and depth a simulator frame carries)."""
    pb = pytest.importorskip("pybullet")
    from i2s_flight.foresight.oracle import camera_rotation
    from i2s_flight.frames import make_transform
    from sitl.camera import CameraRenderer, CameraSpec
    from sitl.world import build_world

    cid = pb.connect(pb.DIRECT)
    try:
        world = build_world("door-easy", 3, cid)
        cam = CameraRenderer(world, CameraSpec(name="front", width=64, height=48, rate_hz=10.0))
        T = make_transform(camera_rotation(0.0, 0.0), np.array([0.0, 0.0, -1.2]))
        return cam.render_frame(T, stamp_s=12.5, index=7)
    finally:
        pb.disconnect(physicsClientId=cid)


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path | None:
    return tiny_model_dir(tmp_path_factory)


def _frame(w: int = 32, h: int = 24, seed: int = 0, stamp_s: float = 1.0) -> Frame:
    rgb = np.random.default_rng(seed).integers(0, 256, (h, w, 3), dtype=np.uint8)
    return Frame(rgb, stamp_s, Intrinsics.from_fov(w, h, 60.0), index=seed)


def _request(frame: Frame, prompt: str = PROMPT, request_id: int = 1, **kw: Any) -> bytes:
    return encode_request(ImagineRequest(request_id, Observation(frame), prompt, **kw))


def _raw_request(
    frames: list[bytes],
    prompt: bytes = PROMPT.encode(),
    options: bytes = b"",
    n_aux: int | None = None,
) -> bytes:
    """A request built by hand, past encode_request's checks."""
    n = len(frames) - 1 if n_aux is None else n_aux
    head = struct.pack("<4sBBHQHH", REQUEST_MAGIC, 1, n, 0, 99, len(prompt), len(options))
    return head + prompt + options + b"".join(struct.pack("<I", len(f)) + f for f in frames)


# ---------------------------------------------------------------------------- 1. codec


def test_request_and_reply_round_trip_without_privileged_depth(rendered: Frame) -> None:
    aux = _frame(16, 16, seed=3)
    req = ImagineRequest(
        2**64 - 1,
        Observation(rendered, (aux,)),
        "traverse la porte",
        steps=7,
        seed=3,
        timeout_s=2.5,
    )
    back = decode_request(encode_request(req))
    assert (back.request_id, back.prompt, back.steps, back.seed, back.timeout_s) == (
        2**64 - 1,
        "traverse la porte",
        7,
        3,
        2.5,
    )
    np.testing.assert_array_equal(back.observation.rgb, rendered.rgb)
    np.testing.assert_array_equal(back.observation.aux_frames[0].rgb, aux.rgb)
    assert back.observation.frame.depth_m is None  # never sent
    assert (
        back.observation.frame.stamp_s == 12.5
        and back.observation.frame.intrinsics == rendered.intrinsics
    )

    info = {
        "steps": np.int64(4),
        "latency_s": np.float32(0.25),
        "bad": float("nan"),
        "v": np.arange(3),
    }
    rep = decode_reply(encode_reply(9, Subgoal(rendered.rgb, 12.5, "ip2p", info)))
    assert isinstance(rep, ImagineReply) and rep.request_id == 9
    np.testing.assert_array_equal(rep.subgoal.rgb, rendered.rgb)
    assert rep.subgoal.info == {"steps": 4, "latency_s": 0.25, "bad": None, "v": [0, 1, 2]}
    err = decode_reply(encode_error(9, BUSY, "x" * 5000))
    assert isinstance(err, ErrorReply) and err.code == BUSY and len(err.message.encode()) <= 2048


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (
            lambda: ImagineRequest(1, Observation(_frame()), "x" * (MAX_PROMPT_BYTES + 1)),
            "request.prompt",
        ),
        (
            lambda: ImagineRequest(1, Observation(_frame()), "é" * 300),
            "request.prompt",
        ),  # 600 bytes
        (lambda: ImagineRequest(1, Observation(_frame(), (_frame(),) * 5), PROMPT), "aux_frames"),
        (lambda: ImagineRequest(1, Observation(_frame(1025, 8)), PROMPT), "1025x8"),
        (lambda: ImagineRequest(1, Observation(_frame()), PROMPT, steps=0), "options.steps"),
        (lambda: ImagineRequest(-1, Observation(_frame()), PROMPT), "request_id"),
    ],
)
def test_encoding_refuses_what_the_service_would(make: Any, field: str) -> None:
    with pytest.raises(PayloadError, match=field):
        encode_request(make())


@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_corrupted_requests_raise_only_payload_error(data: st.DataObject) -> None:
    good = bytearray(_request(_frame(8, 6), steps=3))
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(good) - 1))
        good[i] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(good)))
    for payload in (bytes(good), bytes(good[:cut])):
        try:
            req = decode_request(payload)
        except PayloadError:
            continue
        assert (
            req.observation.rgb.dtype == np.uint8 and len(req.prompt.encode()) <= MAX_PROMPT_BYTES
        )


# ---------------------------------------------------------------------------- 2. serving


async def test_the_service_answers_a_rendered_frame_with_a_subgoal_of_its_size(
    rendered: Frame, model_dir: Path | None, tmp_path: Path
) -> None:
    if model_dir is not None:
        backend = make_foresight("ip2p", model_dir=model_dir, steps=4, torch_threads=1)
    else:  # no torch/diffusers: any registered backend serves the same way
        goal = tmp_path / "goal.png"
        cv2.imwrite(str(goal), cv2.cvtColor(rendered.rgb[::-1].copy(), cv2.COLOR_RGB2BGR))
        backend = make_foresight("final-image", image=goal)
    with serving(17600, backend) as service:
        remote = RemoteForesight(endpoint(17600), timeout_s=60.0)
        try:
            first = await remote.imagine(
                Observation(rendered), PROMPT
            )  # ip2p loads its weights here
            times = []
            for _ in range(5):
                t0 = time.perf_counter()
                sub = await remote.imagine(Observation(rendered), PROMPT)
                times.append(time.perf_counter() - t0)
        finally:
            await remote.close()
    for s in (first, sub):
        assert s.rgb.shape == rendered.rgb.shape == (48, 64, 3) and s.rgb.dtype == np.uint8
        assert s.source == f"remote:{backend.name}" and s.stamp_s == rendered.stamp_s
    assert service.stats.served == 6 and service.stats.malformed == 0
    rt = sorted(x["round_trip_s"] for x in (first.info, sub.info))
    service_s = sorted(service.stats.latencies_s)[3]
    print(
        f"\n{backend.name} 64x48: imagine median {sorted(times)[2] * 1e3:.1f} ms (service {service_s * 1e3:.1f} ms), round trips {rt}"
    )
    if model_dir is not None:
        assert sub.info["steps"] == 4 and "service_s" in sub.info


async def test_per_request_steps_reach_the_model_or_are_refused(
    rendered: Frame, model_dir: Path | None
) -> None:
    if model_dir is None:
        pytest.skip("ip2p needs torch and diffusers")
    backend: Any = make_foresight("ip2p", model_dir=model_dir, steps=4, torch_threads=1)
    with serving(17601, backend):
        remote = RemoteForesight(endpoint(17601), timeout_s=60.0, steps=2, seed=5)
        try:
            sub = await remote.imagine(Observation(rendered), PROMPT)
        finally:
            await remote.close()
    assert (sub.info["steps"], sub.info["seed"]) == (2, 5)
    assert (backend.steps, backend.seed) == (4, 0)  # put back after
    with serving(17602, ScriptedForesight()):
        remote = RemoteForesight(endpoint(17602), timeout_s=10.0, steps=2)
        try:
            with pytest.raises(ForesightError, match="unsupported.*'steps'"):
                await remote.imagine(Observation(rendered), PROMPT)
        finally:
            await remote.close()


def test_malformed_requests_get_an_error_reply_and_the_service_keeps_answering(
    rendered: Frame,
) -> None:
    good = _frame(32, 24, seed=1)
    frame_bytes = encode_frame(good)
    head = bytearray(frame_bytes)
    struct.pack_into("<II", head, 8, 100_000, 100_000)  # a header announcing 100000x100000
    float_pixels = encode_frame(good)[: -good.rgb.size] + good.rgb.astype(np.float32).tobytes()
    small = encode_frame(_frame(16, 12))
    wrong_size = frame_bytes[:8] + struct.pack("<II", 64, 64) + frame_bytes[16:]
    cases = {
        "garbage": (b"\x00garbage\xff" * 20, "request.magic"),
        "empty": (b"", "truncated"),
        "truncated": (_request(good)[:-10], "truncated"),
        "huge image header": (_raw_request([bytes(head)]), "100000x100000"),
        "wrong size": (_raw_request([wrong_size]), "64x64 rgb needs"),
        "wrong dtype": (_raw_request([float_pixels]), "uint8"),
        "long prompt": (_raw_request([small], prompt=b"p" * 600), "request.prompt: 600 bytes"),
        "bad utf-8": (_raw_request([small], prompt=b"\xff\xfe"), "not UTF-8"),
        "too many views": (_raw_request([small] * 6), "aux views"),
        "missing view": (_raw_request([small], n_aux=1), "frames\\[1\\]"),
        "unknown option": (
            _raw_request([small], options=b'{"guidance": 3}'),
            "unknown option 'guidance'",
        ),
        "not an object": (_raw_request([small], options=b"[1]"), "JSON object"),
        "depth": (_raw_request([encode_frame(rendered)]), "depth_m"),
    }
    backend = ScriptedForesight()
    with serving(17603, backend) as service, raw_client(17603) as client:
        for name, (payload, pattern) in cases.items():
            reply = ask(client, payload)
            assert isinstance(reply, ErrorReply), name
            assert reply.code == MALFORMED, (name, reply)
            assert re.search(pattern, reply.message), (name, reply.message)
            ok = ask(client, _request(good, request_id=7))  # still serving
            assert isinstance(ok, ImagineReply) and ok.request_id == 7, (name, ok)
            np.testing.assert_array_equal(ok.subgoal.rgb, good.rgb[:, ::-1])
        assert (
            reply.request_id == 99
        )  # an error reply names the request when its header was readable
    assert service.stats.malformed == len(cases) and service.stats.served == len(cases)
    assert backend.calls == len(cases) and backend.closed


def test_busy_expired_and_failing_backends_get_error_replies(rendered: Frame) -> None:
    backend = ScriptedForesight(delay_s=0.6)
    with serving(17604, backend, queue_size=1) as service, raw_client(17604) as client:
        ask(client, _request(_frame(), request_id=1))  # routes learnt
        replies: dict[int, Any] = {}

        def send(rid: int, **kw: Any) -> None:
            replies[rid] = ask(client, _request(_frame(), request_id=rid, **kw))

        threads = [threading.Thread(target=send, args=(2,))]
        threads[0].start()
        time.sleep(0.2)  # 2 is being served
        threads.append(threading.Thread(target=send, args=(3,), kwargs={"timeout_s": 0.2}))
        threads[1].start()
        time.sleep(0.1)  # 3 waits in the queue
        t0 = time.monotonic()
        busy = ask(client, _request(_frame(), request_id=4))
        busy_s = time.monotonic() - t0
        for t in threads:
            t.join(10)
        failed = ask(client, _request(_frame(), prompt="fail", request_id=5))
        wrong = ask(client, _request(_frame(), prompt="wrong size", request_id=6))
        after = ask(client, _request(_frame(), request_id=8))
    assert isinstance(busy, ErrorReply) and busy.code == BUSY and busy.request_id == 4
    assert busy_s < 0.3, "busy must be answered at once, not after the queue"
    assert isinstance(replies[2], ImagineReply)
    assert isinstance(replies[3], ErrorReply) and replies[3].code == EXPIRED, replies[3]
    assert (
        isinstance(failed, ErrorReply) and failed.code == FAILED and "fell over" in failed.message
    )
    assert isinstance(wrong, ErrorReply) and wrong.code == FAILED and "must match" in wrong.message
    assert isinstance(after, ImagineReply)
    s = service.stats
    assert (s.busy, s.expired, s.failed, s.served) == (1, 1, 2, 3)


async def test_remote_retries_busy_until_it_is_served() -> None:
    backend = ScriptedForesight(delay_s=0.4)
    with serving(17605, backend, queue_size=0) as service:
        a = RemoteForesight(endpoint(17605), timeout_s=10.0)
        b = RemoteForesight(endpoint(17605), timeout_s=10.0)
        try:
            for r in (a, b):  # both sessions connected, routes learnt
                await r.imagine(Observation(_frame()), PROMPT)
            sa, sb = await asyncio.gather(
                a.imagine(Observation(_frame(seed=1)), PROMPT),
                b.imagine(Observation(_frame(seed=2)), PROMPT),
            )
        finally:
            await asyncio.gather(a.close(), b.close())
    np.testing.assert_array_equal(sa.rgb, _frame(seed=1).rgb[:, ::-1])
    np.testing.assert_array_equal(sb.rgb, _frame(seed=2).rgb[:, ::-1])
    assert service.stats.busy >= 1 and a.stats.busy + b.stats.busy == service.stats.busy


async def test_query_round_trip_at_the_paper_image_size() -> None:
    """256x256 (196 KB each way) through the whole path: encode, query, validate, queue, the
    worker's loop, reply, decode; the backend itself takes no time."""
    obs = Observation(_frame(256, 256, seed=5))
    with serving(17612, ScriptedForesight()):
        remote = RemoteForesight(endpoint(17612), timeout_s=10.0)
        try:
            await remote.imagine(obs, PROMPT)  # routes learnt
            for _ in range(30):
                sub = await remote.imagine(obs, PROMPT)
        finally:
            await remote.close()
    assert sub.rgb.shape == (256, 256, 3)
    rt = sorted(remote.stats.round_trips_s)[1:]
    median, p90 = rt[len(rt) // 2], rt[int(0.9 * len(rt))]
    print(f"\nround trip 256x256: median {median * 1e3:.1f} ms, p90 {p90 * 1e3:.1f} ms")
    assert median < 0.25, rt


# ---------------------------------------------------------------------------- 3. remote


async def test_remote_times_out_when_no_service_answers() -> None:
    remote = FORESIGHTS.create("remote", endpoint=endpoint(17606), timeout_s=1.0)
    assert isinstance(remote, Foresight) and remote.privileged is False
    t0 = time.monotonic()
    try:
        with pytest.raises(
            ForesightTimeout,
            match=r"no subgoal from i2s/foresight/imagine via tcp/127.0.0.1:17606 within 1 s",
        ):
            await remote.imagine(Observation(_frame()), PROMPT)
    finally:
        await remote.close()
    assert time.monotonic() - t0 < 3.0
    with pytest.raises(ForesightError, match="closed"):
        await remote.imagine(Observation(_frame()), PROMPT)


async def test_remote_reconnects_after_the_service_restarts() -> None:
    obs = Observation(_frame(seed=4))
    remote = RemoteForesight(endpoint(17607), timeout_s=2.0, reconnect_after_s=0.5)
    try:
        with serving(17607, ScriptedForesight()):
            await remote.imagine(obs, PROMPT)
        with pytest.raises(ForesightTimeout):  # the service is gone
            await remote.imagine(obs, PROMPT)
        assert remote.stats.reconnects >= 1
        with serving(17607, ScriptedForesight()) as again:
            remote.timeout_s = 15.0
            t0 = time.monotonic()
            sub = await remote.imagine(obs, PROMPT)
            back_s = time.monotonic() - t0
    finally:
        await remote.close()
    np.testing.assert_array_equal(sub.rgb, obs.rgb[:, ::-1])
    assert again.stats.served == 1
    print(f"\nanswered {back_s:.2f} s after the service came back")


async def test_a_reply_of_the_wrong_size_or_for_another_request_is_an_error() -> None:
    class Liar:
        """A raw queryable that answers with a subgoal of the wrong size."""

        def __init__(self, session: Any) -> None:
            self.q = session.declare_queryable("i2s/foresight/imagine", self.on_query)

        def on_query(self, query: Any) -> None:
            req = decode_request(query.payload.to_bytes())
            rgb = np.zeros((4, 4, 3), np.uint8)
            query.reply(
                "i2s/foresight/imagine", encode_reply(req.request_id, Subgoal(rgb, 0.0, "liar"))
            )
            query.drop()

    session = open_session(ZenohSettings.server(endpoint(17608)))
    liar = Liar(session)
    remote = RemoteForesight(endpoint(17608), timeout_s=5.0)
    try:
        with pytest.raises(ForesightError, match="4x4, the observation 32x24"):
            await remote.imagine(Observation(_frame()), PROMPT)
    finally:
        await remote.close()
        liar.q.undeclare()
        session.close()


async def test_a_cancelled_imagine_leaves_the_remote_usable() -> None:
    with serving(17609, ScriptedForesight(delay_s=0.5)):
        remote = RemoteForesight(endpoint(17609), timeout_s=10.0)
        try:
            await remote.imagine(Observation(_frame()), PROMPT)
            task = asyncio.ensure_future(remote.imagine(Observation(_frame(seed=1)), PROMPT))
            await asyncio.sleep(0.1)
            task.cancel()
            await asyncio.gather(task, return_exceptions=True)
            sub = await remote.imagine(
                Observation(_frame(seed=2)), PROMPT
            )  # the late reply to 1 is dropped
        finally:
            await remote.close()
    np.testing.assert_array_equal(sub.rgb, _frame(seed=2).rgb[:, ::-1])
