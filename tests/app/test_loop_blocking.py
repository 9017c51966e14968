"""Nothing blocks the event loop: a whole mission on the embedded SITL, flown in-process as
``i2s-flight mission`` flies it, with asyncio's debug mode on and ``slow_callback_duration``
at 20 ms, logs no slow callback (asyncio's "Executing <...> took 0.0xx seconds" warning).
A blocking file write, fsync, PNG encode or Zenoh query on the loop would show up there.
Embedded SITL instances 166-169 ($I2S_SITL_INSTANCES).

Marked ``flight``: asyncio times a callback by the wall clock, so on a loaded machine the OS
taking the CPU away (or another thread holding the GIL) also counts. On the 2-core box with
a load average of 4, about one run in two logged a 20-30 ms "callback" that only woke an
``Event.wait``: preemption, not blocking. Fly it on a quiet machine.
"""

from __future__ import annotations

import asyncio
import json
import logging
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from i2s_flight.app.flier import EXIT_OK, FlyOptions
from i2s_flight.app.flightlog import read_log
from i2s_flight.app.fly import fly

SLOW_CALLBACK_S = 0.02

HOP = """\
name: hop
sim:
  world: plain
vehicle: {connection: sitl}
camera: {width: 64, height: 64, fps: 15}
steps:
  - skill: takeoff
    alt_m: 1.0
  - skill: hold
    duration_s: 2.0
  - skill: land
"""


class _DebugLoopPolicy(asyncio.DefaultEventLoopPolicy):
    """Every new loop (``asyncio.run`` makes one) in debug mode, 20 ms slow callbacks."""

    def new_event_loop(self) -> asyncio.AbstractEventLoop:
        loop = super().new_event_loop()
        loop.set_debug(True)
        loop.slow_callback_duration = SLOW_CALLBACK_S
        return loop


@pytest.fixture
def debug_loops() -> Iterator[None]:
    previous = asyncio.get_event_loop_policy()
    asyncio.set_event_loop_policy(_DebugLoopPolicy())
    try:
        yield
    finally:
        asyncio.set_event_loop_policy(previous)


class _Records(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.records: list[logging.LogRecord] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.records.append(record)


@pytest.fixture(autouse=True)
def _instances(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("I2S_SITL_INSTANCES", "166-169")


# slow, not flight: on a loaded 2-core machine one or two 20-30 ms callbacks show up in
# steps that only wake an Event or a timer (OS preemption, not blocking I/O), so it is not
# yet a gate for CI; issue 17 keeps the done-when line open until it passes on a quiet one.
@pytest.mark.slow
@pytest.mark.timeout(240)
def test_a_whole_sitl_mission_never_blocks_the_loop_for_20_ms(
    tmp_path: Path, debug_loops: None
) -> None:
    mission = tmp_path / "hop.yaml"
    mission.write_text(HOP)
    out = tmp_path / "runs"
    asyncio_log = logging.getLogger("asyncio")
    handler, level = _Records(), asyncio_log.level
    asyncio_log.addHandler(handler)
    asyncio_log.setLevel(logging.DEBUG)
    try:
        code = fly(FlyOptions(path=mission, out=out, live=False, plots=False))
    finally:
        asyncio_log.removeHandler(handler)
        asyncio_log.setLevel(level)
    (run,) = list(out.iterdir())
    summary: dict[str, Any] = json.loads((run / "summary.json").read_text())
    assert code == EXIT_OK, summary
    # Every setpoint sent is in the log, written by its thread.
    setpoints = read_log(run / "flight.jsonl", kinds=("setpoint",))
    assert len(setpoints) == summary["setpoints_sent"] > 0
    messages = [r.getMessage() for r in handler.records if r.levelno >= logging.WARNING]
    slow = [m for m in messages if m.startswith("Executing ")]
    assert slow == [], f"{len(slow)} callbacks held the loop over 20 ms:\n" + "\n".join(slow)
    # Debug mode also reports unawaited coroutines, lost task exceptions and calls into the
    # loop from a wrong thread: none of those either.
    assert messages == [], "\n".join(messages)
