"""The frame clock: advance wakes every parked task and returns only once each has parked
again or finished, sleeps count frames' sim time, a dead peer is a ClockStalled."""

from __future__ import annotations

import asyncio

import pytest

from i2s_flight.frame_clock import ClockStalled, FrameClock, WallClock


async def test_advance_returns_only_after_the_woken_task_has_parked_again() -> None:
    clock = FrameClock(stall_s=5.0, settle_s=5.0)
    seen: list[tuple[str, float]] = []

    async def skill() -> None:
        for _ in range(3):
            await clock.park()
            seen.append(("woke", clock.now_s()))
            await asyncio.sleep(0.05)  # a decision that takes wall time but no sim time
            seen.append(("decided", clock.now_s()))

    task = asyncio.ensure_future(skill())
    await asyncio.sleep(0)  # the skill parks
    for t in (0.1, 0.2, 0.3):
        await clock.advance(t)
        seen.append(("acked", t))
    await task
    assert seen == [
        ("woke", 0.1),
        ("decided", 0.1),
        ("acked", 0.1),
        ("woke", 0.2),
        ("decided", 0.2),
        ("acked", 0.2),
        ("woke", 0.3),
        ("decided", 0.3),
        ("acked", 0.3),
    ]
    assert clock.unsettled == 0


async def test_a_joined_task_holds_the_pump_before_its_first_park() -> None:
    clock = FrameClock(stall_s=5.0, settle_s=5.0)
    order: list[str] = []

    async def mission() -> None:
        await asyncio.sleep(0.1)  # e.g. a command's acknowledgement, before any wait
        order.append("command acknowledged")
        await clock.park()

    task = asyncio.ensure_future(mission())
    clock.join(task)
    await clock.advance(0.1)
    order.append("frame acknowledged")
    task.cancel()
    assert order == ["command acknowledged", "frame acknowledged"]


async def test_a_skill_run_as_a_child_task_hands_the_part_back_when_it_ends() -> None:
    clock = FrameClock(stall_s=5.0, settle_s=5.0)
    order: list[str] = []

    async def skill() -> None:
        await clock.park()
        order.append(f"skill ends at {clock.now_s()}")

    async def mission() -> None:
        child = asyncio.ensure_future(skill())
        clock.delegate(child)
        await child
        await asyncio.sleep(0.1)  # between two skills: busy, no frame may pass
        order.append("next skill starts")
        await clock.park()

    task = asyncio.ensure_future(mission())
    clock.join(task)
    await asyncio.sleep(0.01)  # the child parks
    await clock.advance(0.1)
    order.append("frame 0.1 acknowledged")
    await clock.advance(0.2)
    order.append("frame 0.2 acknowledged")
    task.cancel()
    assert order == [
        "skill ends at 0.1",
        "next skill starts",
        "frame 0.1 acknowledged",
        "frame 0.2 acknowledged",
    ]
    assert clock.unsettled == 0


async def test_a_task_that_ends_no_longer_holds_the_pump() -> None:
    clock = FrameClock(stall_s=5.0, settle_s=2.0)

    async def once() -> None:
        await clock.park()

    task = asyncio.ensure_future(once())
    await asyncio.sleep(0)
    t0 = asyncio.get_running_loop().time()
    await clock.advance(0.1)  # the task wakes and ends
    assert task.done()
    await clock.advance(0.2)  # nobody is parked: returns at once
    assert asyncio.get_running_loop().time() - t0 < 1.0
    assert clock.unsettled == 0


async def test_sleep_counts_sim_time_in_frames() -> None:
    clock = FrameClock(stall_s=5.0, settle_s=5.0)
    await clock.advance(1.0)
    woke: list[float] = []

    async def sleeper() -> None:
        await clock.sleep(0.1)
        woke.append(clock.now_s())

    task = asyncio.ensure_future(sleeper())
    await asyncio.sleep(0)
    t = 1.0
    while not task.done():
        t = round(t + 1 / 30, 6)
        await clock.advance(t)
    assert woke and woke[0] >= 1.1 - 1e-9
    assert woke[0] - 1.1 < 1 / 30  # the first frame at or after the end


async def test_repeat_runs_once_per_frame_after_the_tasks_settle() -> None:
    clock = FrameClock(stall_s=5.0, settle_s=5.0)
    calls: list[float] = []
    handle = clock.repeat(lambda: calls.append(clock.now_s()), 0.05)
    for t in (0.1, 0.2):
        await clock.advance(t)
    handle.cancel()
    await clock.advance(0.3)
    assert calls == [0.1, 0.2]


async def test_a_busy_task_past_the_settle_limit_is_counted_not_waited_for_ever() -> None:
    clock = FrameClock(stall_s=5.0, settle_s=0.2)

    async def stuck() -> None:
        await clock.park()
        await asyncio.sleep(3.0)  # never parks again in time

    task = asyncio.ensure_future(stuck())
    await asyncio.sleep(0)
    await clock.advance(0.1)
    assert clock.unsettled == 1
    task.cancel()


async def test_no_frame_for_the_stall_limit_raises() -> None:
    clock = FrameClock(stall_s=0.2, settle_s=1.0)
    with pytest.raises(ClockStalled, match="no frame for"):
        await clock.park()


async def test_wall_clock_ticks_on_the_wall() -> None:
    clock = WallClock()
    assert not clock.frame_driven
    t0 = clock.now_s()
    await clock.tick(0.05)
    assert clock.now_s() - t0 >= 0.04
    calls: list[int] = []
    handle = clock.repeat(lambda: calls.append(1), 0.01)
    await asyncio.sleep(0.1)
    handle.cancel()
    assert len(calls) >= 3


def test_bad_limits_are_refused() -> None:
    with pytest.raises(ValueError, match="stall_s and settle_s must be > 0"):
        FrameClock(stall_s=0.0)
