"""What the drone's and the arm's fliers share: the options, the exit codes, the live
display and the servo names' checks (:mod:`.fly` picks a flier, :mod:`.fly_arm` is the
arm's; both import this, neither the other's internals).
"""

from __future__ import annotations

import asyncio
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rich.console import Console
from rich.live import Live
from rich.table import Table

from mission_skills.schema import AnyMission

EXIT_OK, EXIT_FAILED, EXIT_INVALID, EXIT_LINK_LOST = 0, 1, 2, 3


@dataclass
class FlyOptions:
    path: Path
    connect: str | None = None
    seed: int = 0
    world: str | None = None  # the embedded SITL's scene (SIM_WORLDS); None: the mission's
    foresight: str | None = None
    autopilot: str | None = None  # backend: mavlink or mavsdk
    controller: str | None = None
    sitl_autopilot: str = "px4"  # dialect of the embedded SITL
    out: Path = Path("runs")
    live: bool = True
    plots: bool = True
    task: str | None = None  # arm missions: the simulated task instead of robot.task
    deterministic: bool = False  # the flight on the embedded SITL's frames (frame clock)
    record: bool = True  # <run>/flight.rrd, the Rerun recording (app/recorder.py)
    view: bool = False  # serve the recording live (Rerun's web viewer on loopback)
    view_host: str = "127.0.0.1"
    view_port: int = 9090


class Progress:
    """The live display: skill, subgoal, photometric error, speed, mode."""

    def __init__(self, console: Console, enabled: bool) -> None:
        self.console = console
        self.enabled = enabled and console.is_terminal
        self.state: dict[str, Any] = {}
        self._last_line = 0.0
        self.live: Live | None = None

    def __call__(self, **kw: Any) -> None:
        self.state.update(kw)
        if self.live is not None:
            self.live.update(self.render())
        elif time.monotonic() - self._last_line > 2.0:
            self._last_line = time.monotonic()
            self.console.print(self.line())

    def _subgoal(self) -> str:
        """``k of at most N`` (the skill's subgoal budget), or ``k``."""
        s = self.state
        k, n = s.get("subgoal", "-"), s.get("subgoals")
        return f"{k} of at most {n}" if n is not None and k != "-" else str(k)

    def _pe(self) -> str:
        pe, eps = self.state.get("pe"), self.state.get("eps_phi")
        if pe is None:
            return "-"
        return f"{pe:.0f}" + (f" (eps_phi {eps:g})" if eps is not None else "")

    def line(self) -> str:
        s = self.state
        return (
            f"t={s.get('t_s', 0.0):6.1f}s  skill={s.get('skill', '-')}  {s.get('status', '')}  "
            f"subgoal={self._subgoal()}  PE={self._pe()}  "
            f"speed={s.get('speed_m_s', 0.0):.2f} m/s  mode={s.get('mode', '-')}"
        )

    def render(self) -> Table:
        t = Table(title="i2s-flight mission", show_header=False)
        for k in ("t_s", "skill", "status", "subgoal", "pe", "speed_m_s", "mode", "height_m"):
            v = self.state.get(k, "-")
            text = f"{v:.2f}" if isinstance(v, float) else str(v)
            if k == "subgoal":
                text = self._subgoal()
            elif k == "pe":
                text = self._pe()
            t.add_row(k, text)
        return t


def invalid(console: Console, e: Exception) -> int:
    """Report a bad backend name or option (before anything connects); EXIT_INVALID."""
    msg = e.args[0] if isinstance(e, KeyError) and e.args else str(e)
    console.print(f"invalid mission or option: {msg}", style="red", markup=False, soft_wrap=True)
    return EXIT_INVALID


def check_servo_names(mission: AnyMission, opts: FlyOptions) -> None:
    """The foresight and controller names exist (the ``--controller`` override applied),
    and the foresight timeout is valid; any kind of mission."""
    import i2s_flight.foresight  # noqa: F401
    import i2s_flight.servo  # noqa: F401  (registers the controllers)
    from i2s_flight.app.wiring import FORESIGHT_BUILDERS_BY_KIND
    from i2s_flight.foresight.base import FORESIGHTS
    from i2s_flight.servo.base import CONTROLLERS

    builders = FORESIGHT_BUILDERS_BY_KIND[mission.kind]
    fs = opts.foresight or (mission.foresight.backend if mission.foresight else None)
    if fs is not None and fs not in FORESIGHTS and fs not in builders:
        raise KeyError(
            f"--foresight / foresight.backend: unknown {fs!r}; known: {', '.join(FORESIGHTS.names())}"
        )
    for i, step in enumerate(mission.steps):
        name = getattr(step, "controller", None)
        if opts.controller:
            step_ctl = opts.controller
            if name is not None and name != step_ctl:
                object.__setattr__(step, "controller", step_ctl)
                # The mission's controller_options belong to the controller it names.
                object.__setattr__(step, "controller_options", {})
            name = step_ctl if name is not None else None
        if name is not None and name not in CONTROLLERS:
            raise KeyError(
                f"steps[{i}].controller: unknown {name!r}; known: {', '.join(CONTROLLERS.names())}"
            )
    foresight_timeout_s(mission)


def needs_privileged(mission: AnyMission, opts: FlyOptions) -> bool:
    """Whether the embedded simulator (SITL or arm agent) must serve its privileged outputs
    (true poses, renders, the world): only for the privileged foresights, the oracle and
    ``final-image`` without an image. A learned foresight flies on what a real vehicle or
    arm gives."""
    name, options, _ = _foresight_choice(mission, opts)
    return name == "oracle" or (name == "final-image" and "image" not in options)


def _foresight_choice(
    mission: AnyMission, opts: FlyOptions
) -> tuple[str | None, dict[str, Any], str]:
    """The foresight the flight uses (``--foresight`` over the mission's), its options and
    where it was chosen, for the checks that need it before anything connects."""
    fs = mission.foresight
    if opts.foresight:
        return opts.foresight, {}, "--foresight"
    return (fs.backend, dict(fs.options), "foresight.backend") if fs else (None, {}, "")


def uses_camera(mission: AnyMission) -> bool:
    """Whether any step's skill reads the camera; missions without one open no camera."""
    from mission_skills import catalog  # noqa: F401  (registers every skill)
    from mission_skills.skill import skill_uses_camera

    return any(skill_uses_camera(step.skill) for step in mission.steps)


#: A camera mission refuses to arm when its camera has sent nothing for this long.
FIRST_FRAME_TIMEOUT_S = 10.0


async def first_frame(camera: Any, what: str, timeout_s: float = FIRST_FRAME_TIMEOUT_S) -> None:
    """Wait for the camera's first frame, before anything arms; RuntimeError if none comes.

    Without it a camera mission armed and took off, then failed in the air on a stale
    camera (issue 16 #10). Polls without taking the frame: the skills' frame order stays."""
    deadline = time.monotonic() + timeout_s
    while camera.latest_nowait() is None:
        if time.monotonic() >= deadline:
            raise RuntimeError(
                f"camera {what}: no frame within {timeout_s:g} s; not arming (the mission's "
                f"skills need the camera: is its stream running?)"
            )
        await asyncio.sleep(0.05)


def check_privileged_needs_sim(mission: AnyMission, opts: FlyOptions, simulated: bool) -> None:
    """A privileged foresight (the oracle, ``final-image`` without an image) reads the
    simulator's world: on a real vehicle the mission is invalid, refused before anything is
    sent (issue 16 #11: it was refused after connecting, exit 1)."""
    if simulated or not needs_privileged(mission, opts):
        return
    name, _, where = _foresight_choice(mission, opts)
    raise ValueError(
        f"{where}: {name!r} is privileged (it reads the simulator's world) and this mission "
        f"connects to a real vehicle; use a learned foresight (warp, ip2p) or remote"
    )


def foresight_timeout_s(mission: AnyMission) -> float:
    """``foresight.options.timeout_s``: the longest one subgoal may take to imagine; longer
    and the skill aborts (hold, land). Default 30 s."""
    from mission_skills.imagine_servo import DEFAULT_FORESIGHT_TIMEOUT_S

    options = mission.foresight.options if mission.foresight else {}
    value = options.get("timeout_s", DEFAULT_FORESIGHT_TIMEOUT_S)
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not (number and math.isfinite(value) and value > 0):
        where = mission.where(("foresight", "options", "timeout_s"))
        raise ValueError(
            f"{where}: foresight.options.timeout_s: expected seconds > 0, got {value!r}"
        )
    return float(value)


class LiveDisplay:
    """``with LiveDisplay(progress):`` shows ``progress`` as a live table while it runs
    (when enabled and on a terminal)."""

    def __init__(self, progress: Progress) -> None:
        self.progress = progress

    def __enter__(self) -> None:
        if self.progress.enabled:
            self.progress.live = Live(
                self.progress.render(), console=self.progress.console, refresh_per_second=4
            )
            self.progress.live.__enter__()

    def __exit__(self, *exc: object) -> None:
        if self.progress.live is not None:
            self.progress.live.__exit__(None, None, None)
            self.progress.live = None
