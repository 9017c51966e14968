"""The ``ip2p`` foresight on tiny models built from configs and saved to a folder: a
subgoal from a PyBullet frame, reproducibility, multi-view frames, the event loop kept
free while it imagines, cancellation and clear errors for bad folders."""

from __future__ import annotations

import asyncio
import json
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("diffusers")
pb = pytest.importorskip("pybullet")

from i2s_flight.foresight import (  # noqa: E402
    FORESIGHTS,
    Foresight,
    ForesightError,
    Observation,
    imagine_checked,
)
from i2s_flight.foresight.ip2p import IP2PForesight  # noqa: E402  (registers "ip2p")
from i2s_flight.foresight.models import MANIFEST, build_pipeline, load_model, save_model  # noqa: E402
from i2s_flight.frames import CameraMount  # noqa: E402
from i2s_flight.types import Frame, Intrinsics  # noqa: E402
from sitl.camera import CameraRenderer, CameraSpec, T_ned_cam  # noqa: E402
from sitl.world import World, build_world  # noqa: E402

torch.set_num_threads(1)
pytestmark = pytest.mark.filterwarnings("ignore:__array__ implementation:DeprecationWarning")
PROMPT = "cross the door"
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def door() -> Iterator[World]:
    cid = pb.connect(pb.DIRECT)
    world = build_world("door-easy", 3, cid)
    yield world
    pb.disconnect(physicsClientId=cid)


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("ip2p") / "tiny"
    save_model(build_pipeline("tiny", seed=0, prompt=PROMPT), d)
    return d


@pytest.fixture(scope="module")
def mv_model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("ip2p") / "tiny-mv"
    save_model(build_pipeline("tiny", n_aux_views=1, seed=1, prompt=PROMPT), d)
    return d


def _render(
    world: World, spec: CameraSpec, p_ned_m: tuple[float, float, float], stamp_s: float
) -> Frame:
    return CameraRenderer(world, spec).render_frame(
        T_ned_cam(np.array(p_ned_m), LEVEL, spec.mount), stamp_s, with_depth=False
    )


def _synthetic(seed: int, size: int = 64) -> Frame:
    rng = np.random.default_rng(seed)
    rgb = np.kron(rng.integers(0, 256, (4, 4, 3)), np.ones((size // 4, size // 4, 1))).astype(
        np.uint8
    )
    return Frame(rgb=rgb, stamp_s=1.0, intrinsics=Intrinsics.from_fov(size, size, 60.0))


def test_importing_the_backend_pulls_in_no_torch_or_diffusers() -> None:
    code = (
        "import sys, i2s_flight.foresight.ip2p, i2s_flight.foresight.models\n"
        "from i2s_flight.foresight import FORESIGHTS\n"
        "assert 'ip2p' in FORESIGHTS.names(), FORESIGHTS.names()\n"
        "bad = {'torch', 'diffusers', 'transformers', 'zenoh', 'sitl', 'pybullet'}\n"
        "print(','.join(sorted(m for m in sys.modules if m.split('.')[0] in bad)))\n"
    )
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == "", f"pulled in: {res.stdout.strip()}"


async def test_a_subgoal_from_a_rendered_frame_through_the_registry(
    door: World, model_dir: Path
) -> None:
    spec = CameraSpec(width=96, height=72)  # not the model's 64x64: resized both ways
    frame = _render(door, spec, (0.0, 0.0, -1.2), stamp_s=12.5)
    fs = FORESIGHTS.create("ip2p", model_dir=model_dir, steps=3, seed=7)
    assert isinstance(fs, Foresight) and fs.privileged is False
    try:
        sub = await imagine_checked(fs, Observation(frame), PROMPT, 60.0)
        assert sub.rgb.shape == (72, 96, 3) and sub.rgb.dtype == np.uint8
        assert (sub.source, sub.stamp_s) == ("ip2p", 12.5)
        assert sub.info["steps"] == 3 and sub.info["model"] == str(model_dir)
        assert 0 < sub.info["latency_s"] < 60 and sub.info["load_s"] > 0
        assert sub.info["prompt"] == PROMPT and sub.info["seed"] == 7
        assert sub.rgb.std() > 1.0  # an image, not a constant fill
        again = await imagine_checked(fs, Observation(frame), PROMPT, 60.0)
        np.testing.assert_array_equal(again.rgb, sub.rgb)  # seeded: same view, same subgoal
        assert "load_s" not in again.info  # loaded once
        moved = _render(door, spec, (0.5, 0.3, -1.2), stamp_s=13.0)
        assert (
            np.abs((await fs.imagine(Observation(moved), PROMPT)).rgb.astype(int) - sub.rgb).max()
            > 10
        )
    finally:
        await fs.close()
    with pytest.raises(ForesightError, match="closed"):
        await fs.imagine(Observation(frame), PROMPT)


async def test_the_folder_reproduces_the_pipeline_it_was_saved_from(tmp_path: Path) -> None:
    pipe = build_pipeline("tiny", seed=3, prompt=PROMPT)
    frame = _synthetic(11)  # the model's size: no resizing on the way
    want = pipe(
        PROMPT,
        image=frame.rgb.astype(np.float32) / 255.0,
        num_inference_steps=4,
        generator=torch.Generator().manual_seed(5),
        output_type="np",
    ).images[0]
    save_model(pipe, tmp_path / "m")
    back = load_model(tmp_path / "m", device="cpu", dtype="auto")
    got = back(
        PROMPT,
        image=frame.rgb.astype(np.float32) / 255.0,
        num_inference_steps=4,
        generator=torch.Generator().manual_seed(5),
        output_type="np",
    ).images[0]
    assert np.abs(got - want).max() < 1e-4
    # the backend with the same seed and steps: the same image, to uint8 rounding
    fs = IP2PForesight(tmp_path / "m", steps=4, seed=5, device="cpu")
    try:
        sub = await fs.imagine(Observation(frame), "")  # "" -> the training prompt
    finally:
        await fs.close()
    assert sub.info["prompt"] == PROMPT
    assert np.abs(sub.rgb.astype(int) - np.round(want * 255).astype(int)).max() <= 1


async def test_a_multi_view_model_takes_the_aux_frames(door: World, mv_model_dir: Path) -> None:
    spec = CameraSpec(width=64, height=64)
    overhead = CameraSpec(
        name="overhead", width=80, height=80, mount=CameraMount(pitch_up_deg=-90.0)
    )
    frame = _render(door, spec, (0.0, 0.0, -1.2), 1.0)
    top_a = _render(door, overhead, (0.0, 0.0, -3.0), 1.0)
    top_b = _render(door, overhead, (1.0, 0.5, -3.0), 1.0)
    fs = IP2PForesight(mv_model_dir, steps=3, scheduler="ddim")
    try:
        a = await imagine_checked(fs, Observation(frame, aux_frames=(top_a,)), PROMPT, 60.0)
        b = await imagine_checked(fs, Observation(frame, aux_frames=(top_b,)), PROMPT, 60.0)
        assert a.rgb.shape == (64, 64, 3) and a.info["n_aux_views"] == 1
        assert a.info["scheduler"] == "ddim"
        assert type(fs.pipeline.scheduler).__name__ == "DDIMScheduler"
        assert np.abs(a.rgb.astype(int) - b.rgb).max() > 0  # the overhead view conditions it
        with pytest.raises(ForesightError, match=r"takes 1 auxiliary view\(s\).*has 0 aux"):
            await fs.imagine(Observation(frame), PROMPT)
    finally:
        await fs.close()


async def test_the_event_loop_keeps_ticking_at_50_hz_while_it_imagines(model_dir: Path) -> None:
    fs = FORESIGHTS.create("ip2p", model_dir=model_dir, steps=20)
    stamps: list[float] = []
    loop = asyncio.get_running_loop()
    imagining = asyncio.Event()

    async def ticker() -> None:  # stands in for the 50 Hz servo / setpoint loop
        while True:
            stamps.append(loop.time())
            await asyncio.sleep(0.02)

    try:
        async with asyncio.TaskGroup() as tg:
            tick = tg.create_task(ticker())
            await asyncio.sleep(0.1)
            imagining.set()
            t0 = loop.time()
            sub = await imagine_checked(fs, Observation(_synthetic(3)), PROMPT, 60.0)
            t1 = loop.time()
            tick.cancel()
    finally:
        await fs.close()
    during = [s for s in stamps if t0 <= s <= t1]
    gaps = np.diff([t0, *during, t1])
    assert t1 - t0 > 0.2, "generation too quick to show anything"
    assert sub.info["steps"] == 20
    assert gaps.max() < 0.05, f"event loop stalled {gaps.max() * 1000:.0f} ms while imagining"
    assert len(during) >= 0.6 * (t1 - t0) / 0.02


async def test_a_cancelled_imagine_stops_the_worker_and_the_backend_stays_usable(
    model_dir: Path,
) -> None:
    fs = IP2PForesight(model_dir, steps=400)
    obs = Observation(_synthetic(4))
    try:
        await fs.load()
        task = asyncio.create_task(fs.imagine(obs, PROMPT))
        await asyncio.sleep(0.3)
        task.cancel()
        with pytest.raises(asyncio.CancelledError):
            await task
        fs.steps = 2
        t0 = asyncio.get_running_loop().time()
        sub = await imagine_checked(fs, obs, PROMPT, 60.0)
        # the 400-step job stopped at its next step instead of finishing first
        assert asyncio.get_running_loop().time() - t0 < 5.0
        assert sub.info["steps"] == 2
    finally:
        await fs.close()


def test_bad_model_folders_are_refused_naming_the_path_and_what_is_missing(
    tmp_path: Path, model_dir: Path
) -> None:
    missing = tmp_path / "nope"
    with pytest.raises(ForesightError, match=r"'.*nope' does not exist"):
        FORESIGHTS.create("ip2p", model_dir=missing)
    empty = tmp_path / "empty"
    empty.mkdir()
    with pytest.raises(ForesightError, match=rf"'.*empty' has no {MANIFEST}"):
        IP2PForesight(empty)
    # a training run's folder (the model in model/): the error points to it (issue 18)
    run = tmp_path / "run"
    shutil.copytree(model_dir, run / "model")
    with pytest.raises(ForesightError, match=r"training run's folder: the model is '.*run/model'"):
        IP2PForesight(run)
    (empty / MANIFEST).write_text("{not json")
    with pytest.raises(ForesightError, match="not valid JSON"):
        IP2PForesight(empty)
    (empty / MANIFEST).write_text(
        json.dumps({"format": "i2s-ip2p", "version": 1, "config": "tiny"})
    )
    with pytest.raises(ForesightError, match=r"incomplete: missing model_index.json, unet, vae"):
        IP2PForesight(empty)
    with pytest.raises(ForesightError, match="unknown scheduler 'heun'; known: euler_ancestral"):
        IP2PForesight(model_dir, scheduler="heun")
    with pytest.raises(ForesightError, match="steps must be an int >= 1, got 0"):
        IP2PForesight(model_dir, steps=0)


async def test_missing_weights_fail_at_load_naming_the_folder(
    tmp_path: Path, model_dir: Path
) -> None:
    broken = tmp_path / "broken"
    shutil.copytree(model_dir, broken)
    for f in (broken / "unet").glob("diffusion_pytorch_model*"):
        f.unlink()
    fs = IP2PForesight(broken)  # the manifest and the parts are there: accepted
    try:
        with pytest.raises(ForesightError, match=r"'.*broken'"):
            await imagine_checked(fs, Observation(_synthetic(1)), PROMPT, 60.0)
    finally:
        await fs.close()


@pytest.mark.gpu
@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
async def test_on_cuda_auto_picks_float16(model_dir: Path) -> None:
    fs = IP2PForesight(model_dir, steps=3)  # device="auto", dtype="auto"
    try:
        await fs.load()
        assert fs.pipeline.device.type == "cuda" and fs.pipeline.unet.dtype == torch.float16
        sub = await imagine_checked(fs, Observation(_synthetic(2)), PROMPT, 60.0)
        assert sub.rgb.shape == (64, 64, 3) and sub.rgb.std() > 1.0
    finally:
        await fs.close()
