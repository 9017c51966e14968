"""The fault schedule is seeded and well formed; the camera and foresight wrappers fail the
real backends (a replayed recording, the final-image foresight) the way the soak needs."""

from __future__ import annotations

import asyncio
import time
from pathlib import Path

import numpy as np
import pytest

from i2s_flight.camera.base import CAMERAS, CameraTimeout
from i2s_flight.camera.replay import write_recording
from i2s_flight.foresight.base import FORESIGHTS, Observation
from i2s_flight.types import Frame, Intrinsics
from soak.schedule import FAULT_KINDS, Fault, ScheduleConfig, plan_faults
from soak.wrappers import DelayedForesight, DropoutCamera, FaultSwitch

K = Intrinsics.from_fov(32, 32, 60.0)


def _frame(k: int) -> Frame:
    rgb = np.full((32, 32, 3), (k * 7) % 255, dtype=np.uint8)
    return Frame(rgb=rgb, stamp_s=k / 50.0, intrinsics=K, index=k)


def test_plans_are_seeded_ordered_and_never_overlap() -> None:
    plans = [plan_faults(0, m) for m in range(40)]
    assert plans == [plan_faults(0, m) for m in range(40)], "same seed, same plan"
    assert plans != [plan_faults(1, m) for m in range(40)]
    cfg = ScheduleConfig()
    kinds = {f.kind for p in plans for f in p}
    assert kinds == set(FAULT_KINDS)
    assert any(not p for p in plans), "some missions fly clean"
    for plan in plans:
        for a, b in zip(plan, plan[1:], strict=False):
            assert a.offset_s + a.duration_s < b.offset_s
        for f in plan:
            assert cfg.first_s <= f.offset_s < cfg.horizon_s
            if f.kind == "link_degrade":
                assert cfg.loss_p[0] <= f.params["loss_p"] <= cfg.loss_p[1]
            if f.kind == "foresight_delay":
                assert f.params["never"] == (f.params["delay_s"] is None)


def test_bad_faults_and_configs_name_the_field() -> None:
    with pytest.raises(ValueError, match="Fault.kind"):
        Fault("meteor", 1.0, 1.0)
    with pytest.raises(ValueError, match="duration_s"):
        Fault("link_cut", 1.0, 0.0)
    with pytest.raises(ValueError, match="weights"):
        ScheduleConfig(weights=(1.0, 1.0))


async def test_dropout_camera_goes_silent_then_comes_back(tmp_path: Path) -> None:
    folder = write_recording(tmp_path / "rec", [_frame(k) for k in range(20)])
    switch = FaultSwitch()
    cam = DropoutCamera(CAMERAS.create("replay", path=folder, rate_hz=50.0, loop=True), switch)
    seen: list[tuple[float, int]] = []

    async def consume() -> None:
        async for f in cam.frames(timeout_s=1.0):
            seen.append((time.monotonic(), f.index))

    async with cam:
        task = asyncio.create_task(consume())
        await asyncio.sleep(0.3)
        switch.set(True)
        t_off = time.monotonic()
        await asyncio.sleep(0.5)
        age_during = cam.age_s()
        with pytest.raises(CameraTimeout):
            await cam.latest(timeout_s=0.1)
        switch.set(False)
        t_on = time.monotonic()
        await asyncio.sleep(0.3)
        task.cancel()
        await asyncio.gather(task, return_exceptions=True)
    before = [t for t, _ in seen if t < t_off]
    during = [t for t, _ in seen if t_off + 0.03 < t < t_on]
    after = [t for t, _ in seen if t > t_on]
    assert len(before) >= 5 and len(after) >= 5
    assert not during, "no frame gets through while the camera is out"
    assert age_during >= 0.45 and cam.is_stale(0.4) is False  # fresh again at the end
    assert switch.hits >= 10  # the dropped frames, taken from the backend


async def test_delayed_foresight_is_late_or_never_and_stays_usable() -> None:
    goal = np.zeros((32, 32, 3), dtype=np.uint8)
    switch = FaultSwitch()
    fs = DelayedForesight(FORESIGHTS.create("final-image", image=goal), switch)
    obs = Observation(_frame(0))
    t0 = time.monotonic()
    await fs.imagine(obs, "cross the door")
    assert time.monotonic() - t0 < 0.2
    switch.set(True, delay_s=0.4, never=False)
    t0 = time.monotonic()
    sub = await fs.imagine(obs, "cross the door")
    assert 0.4 <= time.monotonic() - t0 < 1.0 and sub.rgb.shape == goal.shape
    switch.set(True, delay_s=None, never=True)
    with pytest.raises(TimeoutError):
        await asyncio.wait_for(fs.imagine(obs, "cross the door"), 0.3)  # cancelled cleanly
    switch.set(False)
    assert (await fs.imagine(obs, "cross the door")).rgb.shape == goal.shape
    assert switch.hits == 2
    await fs.close()


def test_the_soak_mission_backs_off_the_door_and_measures_the_wall_distance() -> None:
    from mission_skills.schema import parse_mission
    from soak.mission import in_front_of_wall_m, mission_yaml

    text = mission_yaml(
        3,
        app_url="udpin://0.0.0.0:19500",
        endpoint="tcp/127.0.0.1:19500",
        size=64,
        fps=15.0,
        goto_ned_m=(0.5, 0.1),
        back_off_ned_m=(-1.5, 0.0),
    )
    steps = [s.skill for s in parse_mission(text).steps]
    assert steps == ["takeoff", "goto", "hold", "imagine_servo", "hold", "goto", "land"]
    assert in_front_of_wall_m((2.9, 0.4, -1.0), (3.0, 0.0, -1.0), (1.0, 0.0, 0.0)) == pytest.approx(
        0.1
    )
    assert in_front_of_wall_m((3.5, 0.0), (3.0, 0.0), (2.0, 0.0, 0.0)) == pytest.approx(-0.5)
    # A door facing east: the distance is along its normal.
    assert in_front_of_wall_m((9.0, 1.0), (0.0, 3.0), (0.0, 1.0)) == pytest.approx(2.0)


def test_the_launch_spot_keeps_clear_of_every_wall() -> None:
    from soak.mission import launch_spot_ned_m

    door, normal = (2.66, 0.0, -1.1), (1.0, 0.0, 0.0)
    bounds = ((-1.58, -2.95), (6.62, 2.81))  # the seed-1 room, the far room included

    def spot(n: float, e: float) -> list[float]:
        return [round(float(x), 2) for x in launch_spot_ned_m((n, e), door, normal, bounds, 1.3)]

    assert spot(0.5, 0.2) == [0.5, 0.2]  # clear: stays
    assert spot(-1.14, 0.34) == [-0.28, 0.34]  # seed 1, mission 13: the back wall
    assert spot(3.14, -0.46) == [1.36, -0.46]  # seed 0, mission 8: the door's wall
    assert spot(0.5, 2.6) == [0.5, 1.51]  # a side wall
    assert spot(2.5, -2.9) == [1.36, -1.65]  # a corner by the door
    # No bounds known: only the door's wall.
    assert [
        round(float(x), 2) for x in launch_spot_ned_m((-9.0, 0.0), door, normal, None, 1.3)
    ] == [-9.0, 0.0]
