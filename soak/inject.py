"""Apply a mission's fault plan while it flies; log each fault's start and end.

Each kind has one (apply, clear) pair in :data:`APPLIERS` acting on :class:`FaultTargets`
(the proxy's link state, the camera and foresight switches). Every start and end goes to
``soak.jsonl`` (wall and sim time) and, as an event, to the mission's flight log, and one
progress line is printed. A fault still on when the mission ends is cleared and logged
as ``truncated``.
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from i2s_flight.app.flightlog import FlightLog
from soak.jsonl import JsonlWriter
from soak.proxy import LinkFaults
from soak.schedule import Fault
from soak.wrappers import FaultSwitch


@dataclass
class FaultTargets:
    link: LinkFaults
    camera: FaultSwitch
    foresight: FaultSwitch

    def clear_all(self) -> None:
        self.link.clear()
        self.camera.set(False)
        self.foresight.set(False)


def _camera_on(t: FaultTargets, f: Fault) -> None:
    t.camera.set(True)


def _camera_off(t: FaultTargets) -> None:
    t.camera.set(False)


def _foresight_on(t: FaultTargets, f: Fault) -> None:
    t.foresight.set(True, delay_s=f.params.get("delay_s"), never=bool(f.params.get("never")))


def _foresight_off(t: FaultTargets) -> None:
    t.foresight.set(False)


def _cut_on(t: FaultTargets, f: Fault) -> None:
    t.link.set(cut=True)


def _degrade_on(t: FaultTargets, f: Fault) -> None:
    p = f.params
    t.link.set(
        loss_p=p["loss_p"],
        reorder_p=p["reorder_p"],
        reorder_delay_s=tuple(p["reorder_delay_s"]),
        duplicate_p=p["duplicate_p"],
    )


def _link_off(t: FaultTargets) -> None:
    t.link.clear()


APPLIERS: dict[
    str, tuple[Callable[[FaultTargets, Fault], None], Callable[[FaultTargets], None]]
] = {
    "camera_dropout": (_camera_on, _camera_off),
    "foresight_delay": (_foresight_on, _foresight_off),
    "link_cut": (_cut_on, _link_off),
    "link_degrade": (_degrade_on, _link_off),
}


class Injector:
    """Runs one mission's plan. ``sim_now()`` is the simulator's clock (NaN if unknown);
    ``say(line)`` prints progress; ``t0_wall`` is the mission's start (monotonic)."""

    def __init__(
        self,
        targets: FaultTargets,
        soaklog: JsonlWriter,
        sim_now: Callable[[], float],
        say: Callable[[str], None],
        mission: int,
        first_id: int,
    ) -> None:
        self.targets = targets
        self.soaklog = soaklog
        self.sim_now = sim_now
        self.say = say
        self.mission = mission
        self.next_id = first_id
        self.flightlog: FlightLog | None = None
        self.fired: list[dict[str, Any]] = []

    async def run(self, plan: list[Fault], t0_wall: float) -> None:
        for fault in plan:
            delay = t0_wall + fault.offset_s - time.monotonic()
            if delay > 0:
                await asyncio.sleep(delay)
            await self._one(fault)

    async def _one(self, fault: Fault) -> None:
        apply, clear = APPLIERS[fault.kind]
        fid = self.next_id
        self.next_id += 1
        apply(self.targets, fault)
        start = self._log("fault_start", fid, fault, dict(fault.params))
        self.say(
            f"  fault {fid} {fault.kind} {fault.duration_s:.2f} s"
            + (f" {_params_text(fault.params)}" if fault.params else "")
            + f" (sim {start['sim_s']:.1f} s)"
        )
        truncated = True
        try:
            await asyncio.sleep(fault.duration_s)
            truncated = False
        finally:
            clear(self.targets)
            self._log("fault_end", fid, fault, {"truncated": truncated})
            self.fired.append(start)

    def _log(self, kind: str, fid: int, fault: Fault, extra: dict[str, Any]) -> dict[str, Any]:
        sim = self.sim_now()
        record = self.soaklog.write(
            kind,
            fault_id=fid,
            fault=fault.kind,
            mission=self.mission,
            sim_s=sim if math.isfinite(sim) else None,
            planned_duration_s=fault.duration_s,
            **extra,
        )
        if self.flightlog is not None and not self.flightlog.closed:
            self.flightlog.event(
                f"soak: {kind}", fault_id=fid, fault=fault.kind, sim_s=sim, **extra
            )
        return {**record, "sim_s": sim}


def _params_text(params: dict[str, Any]) -> str:
    parts = []
    for k, v in params.items():
        if isinstance(v, float):
            parts.append(f"{k}={v:.2f}")
        elif isinstance(v, list):
            parts.append(f"{k}=" + "-".join(f"{x:g}" for x in v))
        else:
            parts.append(f"{k}={v}")
    return " ".join(parts)
