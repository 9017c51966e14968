"""``i2s-flight mission PATH``: validate, connect (or start the embedded SITL), fly, report.

1. Validate the whole mission file; on error print file:line, field and value, exit 2,
   before anything is sent to any vehicle.
2. Without ``--connect`` (and with ``vehicle.connection: sitl``) start the embedded SITL.
3. Connect the autopilot, the camera and the foresight; build the runtime.
4. Run the steps (live progress display); SIGINT -> hold, then land.
5. Write the run folder: flight.jsonl, subgoal/reached images, plots, summary.json.
Exit status: 0 success (every step did; in an embedded SITL world with a goal, a door
world, the judge saw it crossed too), 1 failure, 2 invalid mission or arguments, 3 link
lost. The world is the mission's ``sim.world`` (default door), or ``--world``.

Arm missions (``robot:``) take the same steps with the arm agent in place of the autopilot
(:mod:`i2s_flight.app.fly_arm`); :func:`fly` picks the flier from the mission's kind.
"""

from __future__ import annotations

import asyncio
import gc
import importlib
import logging
import math
import signal
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

from rich.console import Console

from i2s_flight.app.console import stderr_console
from i2s_flight.app.flier import (
    EXIT_FAILED,
    EXIT_INVALID,
    EXIT_LINK_LOST,
    EXIT_OK,
    FlyOptions,
    LiveDisplay,
    Progress,
    check_privileged_needs_sim,
    check_servo_names,
    first_frame,
    foresight_timeout_s,
    invalid,
    needs_privileged,
    uses_camera,
)
from mission_skills.schema import (
    GOAL_WORLDS,
    SIM_WORLDS,
    Mission,
    MissionError,
    load_mission,
)

log = logging.getLogger(__name__)

SITL_CONNECTION = "sitl"
# Wall time. The sim-clock judgement (RuntimeConfig.camera_stale_clock="sim") failed CI
# flights (MAVSDK's attitude stamps, a fault right at a skill's start), so it is opt-in.
LOCKSTEP_CAMERA_STALE_S = 1.0


def fly(opts: FlyOptions) -> int:
    console = stderr_console()  # the log handler's: log records print above the live table
    # 1. Validate everything before touching a socket.
    try:
        mission = load_mission(opts.path)
    except MissionError as e:
        console.print("[red]invalid mission[/red]")
        console.print(str(e), markup=False, soft_wrap=True)
        return EXIT_INVALID
    except OSError as e:
        console.print(
            f"cannot read mission {opts.path}: {e}", style="red", markup=False, soft_wrap=True
        )
        return EXIT_INVALID
    return _fliers()[mission.kind](mission, opts, console)


Flier = Callable[[Any, FlyOptions, Console], int]


def _fliers() -> dict[str, Flier]:
    """Mission kind -> the function that runs it (imported lazily: the arm's needs Zenoh)."""
    from i2s_flight.app.fly_arm import fly_arm

    return {"drone": _fly_drone, "arm": fly_arm}


def _fly_drone(mission: Mission, opts: FlyOptions, console: Console) -> int:
    connection = opts.connect or mission.vehicle.connection or SITL_CONNECTION
    world = opts.world or mission.sim.world
    try:
        check_connection(connection, "--connect" if opts.connect else "vehicle.connection")
        _check_names(mission, opts)
        signing = _check_signing(mission, opts)
        _check_deterministic(mission, opts, connection)
        check_privileged_needs_sim(mission, opts, simulated=connection == SITL_CONNECTION)
        if opts.view:
            from i2s_flight.app.recorder import check_view_host

            check_view_host(opts.view_host)
    except (KeyError, ValueError) as e:
        return invalid(console, e)

    from i2s_flight.app.recorder import close_recording, open_recording
    from i2s_flight.app.run_folder import RunFolder
    from i2s_flight.app.run_plots import plot_run

    run = RunFolder(opts.out, mission.name)
    console.print(f"run folder: {run.path}")
    recorder = open_recording(run.path, opts, console)
    sitl = None
    try:
        if connection == SITL_CONNECTION:
            from i2s_flight.app.embedded_sitl import EmbeddedSitl, SitlOptions
            from i2s_flight.app.wiring import signing_key_file

            cam = mission.camera
            sitl = EmbeddedSitl(
                SitlOptions(
                    world=world,
                    seed=opts.seed,
                    autopilot=opts.sitl_autopilot,
                    width=cam.width,
                    height=cam.height,
                    rate_hz=cam.fps,
                    pitch_up_deg=cam.mount.pitch_up_deg,
                    mavlink_key_file=signing_key_file(mission, opts.path),
                    mavlink_key_env=mission.vehicle.signing.key_env
                    if mission.vehicle.signing
                    else None,
                    deterministic=opts.deterministic,
                    privileged=needs_privileged(mission, opts),
                ),
                record_path=run.path / "judge.json",
            )
            console.print(
                f"starting the embedded SITL ({world} world, seed {opts.seed}, {opts.sitl_autopilot}, "
                f"{'deterministic lockstep' if opts.deterministic else 'lockstep'}"
                f"{'' if sitl.options.privileged else '; camera and MAVLink only, no privileged outputs'})"
            )
            sitl.start()
            connection = sitl.url
        progress = Progress(console, opts.live)
        # Before the loop runs: an import reads and compiles files, and a full collection
        # walks the whole heap (80 ms here); in the loop both would hold up the streams.
        for module in _FLIGHT_MODULES:
            importlib.import_module(module)
        gc.collect()
        report, code = asyncio.run(
            _fly_async(mission, opts, connection, sitl, run, progress, signing, recorder)
        )
    finally:
        if sitl is not None:
            sitl.stop()
    recording = close_recording(recorder)  # after the SITL: its judge's record is written
    summary: dict[str, Any] = {
        "mission": mission.name,
        "file": str(opts.path),
        "connection": connection,
        "seed": opts.seed,
        "world": world if sitl is not None else None,
        # Whether the embedded SITL served its privileged outputs (true poses, renders).
        "sitl_privileged": sitl.options.privileged if sitl is not None else None,
        "run_dir": str(run.path),
        "foresight": opts.foresight or (mission.foresight.backend if mission.foresight else None),
        **report,
        "recording": recording,
    }
    if sitl is not None:
        summary["sitl"] = sitl.outcome()
    if sitl is not None and world in GOAL_WORLDS:
        # The world has a goal: the steps may all succeed and the door still be missed.
        judged = summary["sitl"] or {}
        outcome = judged.get("outcome", "unknown")
        if outcome == "running":  # the mission ended and the judge had no verdict
            outcome = "not_crossed"
        summary["outcome"] = outcome
        summary["outcome_detail"] = judged.get("detail", "")
        if code == EXIT_OK and outcome != "crossed":
            code = EXIT_FAILED
    else:
        summary["outcome"] = "completed" if code == EXIT_OK else "failed"
    summary["exit_code"] = code
    run.write_summary(summary)
    if opts.plots:
        try:
            plot_run(run)
        except Exception as e:  # plots are a convenience; never fail a flight on them
            log.warning("plots failed: %s", e)
    colour = "green" if code == EXIT_OK else "red"
    # a failure says what happened; the judge's detail may already begin with its outcome
    detail, said = summary.get("outcome_detail") or "", summary["outcome"]
    if detail and code != EXIT_OK:
        said = detail if detail.startswith(said.replace("_", " ")) else f"{said}: {detail}"
    console.print(
        f"[{colour}]mission {mission.name}: {said} (exit {code})[/{colour}]  {run.path}",
        soft_wrap=True,
    )
    return code


def check_connection(connection: str, source: str) -> None:
    """``sitl`` or a connection string the autopilot backends take, and for a serial port an
    existing character device; else ValueError naming ``source`` (the option or field), the
    value and the expected form."""
    import os
    import stat

    from i2s_flight.autopilot.url import ConnectionUrlError, parse_url

    if connection == SITL_CONNECTION:
        return
    try:
        url = parse_url(connection)
    except ConnectionUrlError as e:
        raise ValueError(f"{source} {connection!r}: {e.reason}") from None
    if url.scheme != "serial":
        return
    try:
        mode = os.stat(url.path).st_mode
    except OSError as e:
        raise ValueError(
            f"{source} {connection!r}: serial port {url.path}: {e.strerror}; expected a "
            f"device such as serial:///dev/ttyACM0:921600"
        ) from None
    if not stat.S_ISCHR(mode):
        raise ValueError(
            f"{source} {connection!r}: {url.path} is not a serial device (not a character "
            f"device); expected e.g. serial:///dev/ttyACM0:921600"
        )


def _check_names(mission: Mission, opts: FlyOptions) -> None:
    """Backend names exist (registries), before anything connects."""
    import i2s_flight.autopilot  # noqa: F401
    import i2s_flight.camera  # noqa: F401
    from i2s_flight.autopilot.base import AUTOPILOTS
    from i2s_flight.camera.base import CAMERAS

    if opts.world is not None and opts.world not in SIM_WORLDS:
        raise KeyError(f"--world: unknown {opts.world!r}; known: {', '.join(SIM_WORLDS)}")
    ap = opts.autopilot or mission.vehicle.autopilot
    if ap not in AUTOPILOTS:
        raise KeyError(
            f"--autopilot / vehicle.autopilot: unknown {ap!r}; known: {', '.join(AUTOPILOTS.names())}"
        )
    if mission.camera.backend not in CAMERAS:
        raise KeyError(
            f"camera.backend: unknown {mission.camera.backend!r}; known: {', '.join(CAMERAS.names())}"
        )
    check_servo_names(mission, opts)


def _check_deterministic(mission: Mission, opts: FlyOptions, connection: str) -> None:
    """--deterministic needs the embedded SITL (its frames are the clock) and a backend
    whose waits can run on them."""
    if not opts.deterministic:
        return
    if connection != SITL_CONNECTION:
        raise ValueError(
            f"--deterministic: needs the embedded SITL (vehicle.connection: sitl, no --connect), "
            f"got connection {connection!r}"
        )
    ap = opts.autopilot or mission.vehicle.autopilot
    if ap != "mavlink":
        raise ValueError(
            f"--deterministic: needs autopilot: mavlink (its waits run on the frame clock), got {ap!r}"
        )
    if mission.camera.backend != "zenoh_stream":
        raise ValueError(
            f"--deterministic: needs camera.backend: zenoh_stream (the SITL's frames), "
            f"got {mission.camera.backend!r}"
        )


def _check_signing(mission: Mission, opts: FlyOptions) -> Any:
    """The MAVLink signing key (read now), and a backend that can sign with it."""
    from i2s_flight.app.wiring import signing_key
    from i2s_flight.autopilot import open_autopilot

    key = signing_key(mission, opts.path)
    if key is not None:
        # Building a backend does no I/O: this asks it whether it takes a key.
        open_autopilot(
            opts.autopilot or mission.vehicle.autopilot, "udpin://0.0.0.0:14540", signing=key
        )
    return key


_FLIGHT_MODULES = (
    "i2s_flight.app.runner",
    "i2s_flight.app.runtime",
    "i2s_flight.app.wiring",
    "i2s_flight.autopilot",
    "i2s_flight.foresight.base",
    "i2s_flight.link.config",
    "mission_skills.skill",
)
"""What :func:`_fly_async` imports; :func:`fly` imports them before its loop starts."""


async def _fly_async(
    mission: Mission,
    opts: FlyOptions,
    url: str,
    sitl: Any,
    run: Any,
    progress: Progress,
    signing: Any = None,
    recorder: Any = None,
) -> tuple[dict[str, Any], int]:
    from i2s_flight.app.runner import run_mission
    from i2s_flight.app.runtime import FlightRuntime, LinkLost, RuntimeConfig
    from i2s_flight.app.wiring import FlightEnv, build_camera, build_foresight, mount_of
    from i2s_flight.autopilot import open_autopilot
    from i2s_flight.autopilot.base import AutopilotError
    from i2s_flight.foresight.base import warm_up
    from i2s_flight.frame_clock import DeterministicClock, FrameClock, TickClock, WallClock
    from i2s_flight.link.config import ZenohSettings, open_session
    from mission_skills.skill import SkillContext

    log_clock: list[Any] = [None]  # the log runs on the autopilot's (sim) time once connected
    # Opening creates the file and starts the log's writer thread: in a thread.
    flightlog = await asyncio.to_thread(
        run.open_log, clock=lambda: log_clock[0]() if log_clock[0] else 0.0
    )
    if recorder is not None:
        recorder.attach(flightlog, run)
    session = None
    ap_options: dict[str, Any] = {"signing": signing} if signing is not None else {}
    # The flight's clock, handed to the autopilot (its waits) and read by the runtime.
    # Deterministic: imagining takes no sim time there, the simulator (and its camera)
    # waits for it, so the wall backstops must outlast the longest subgoal allowed.
    backstop_s = max(60.0, foresight_timeout_s(mission) + 30.0)
    clock: TickClock = (
        DeterministicClock(FrameClock(stall_s=backstop_s, settle_s=backstop_s))
        if opts.deterministic
        else WallClock()
    )
    # Building loads the backend's MAVLink dialect (0.1 s of imports): in a thread.
    ap = await asyncio.to_thread(
        open_autopilot, opts.autopilot or mission.vehicle.autopilot, url, clock=clock, **ap_options
    )
    camera = foresight = None
    try:
        # 3. Connect: every wait has a timeout.
        await ap.connect(timeout_s=mission.vehicle.connect_timeout_s)
        await ap.wait_ready(timeout_s=mission.vehicle.ready_timeout_s)
        flightlog.event(
            "connected",
            url=url,
            autopilot=ap.name,
            signing=signing.fingerprint if signing is not None else None,
        )
        endpoint = (
            sitl.zenoh_endpoint
            if sitl is not None
            else mission.camera.options.get("endpoint", "tcp/127.0.0.1:7447")
        )
        # Only a mission whose skills read the camera opens one (and the Zenoh link, unless
        # its foresight talks over it): a take-off-goto-land mission flies on a vehicle
        # whose camera stream is down (issue 16 #10).
        with_camera = uses_camera(mission)
        if with_camera or mission.foresight is not None or opts.foresight is not None:
            # Zenoh's calls block (opening a session, a world query of up to 5 s): in threads.
            session = await asyncio.to_thread(open_session, ZenohSettings.client(endpoint))
        env = FlightEnv(
            session=session,
            simulated=sitl is not None,
            lockstep=sitl is not None and sitl.options.lockstep,
        )
        if with_camera:
            camera = await asyncio.to_thread(build_camera, mission, env)  # imports its backend
            if recorder is not None:
                camera = recorder.tee(camera)  # every k-th frame into the recording
            await camera.start()
            await first_frame(camera, mission.camera.backend)
        foresight = await asyncio.to_thread(build_foresight, mission, env, opts.foresight)
        if foresight is not None:
            await warm_up(foresight)  # weights load on the ground, not in the first subgoal
        # In lockstep the simulator pauses for the app, so frames arrive as fast as both
        # sides manage together: the wall-clock staleness limit is relaxed there only. Its
        # position streams (sim time) pause with it, so the same goes for their age.
        runtime_cfg = (
            RuntimeConfig(
                camera_stale_s=LOCKSTEP_CAMERA_STALE_S, position_max_age_s=LOCKSTEP_CAMERA_STALE_S
            )
            if env.lockstep
            else RuntimeConfig()
        )
        if opts.deterministic:
            runtime_cfg = RuntimeConfig(camera_stale_backstop_s=backstop_s)
        T_body_cam = mount_of(mission.camera).T_body_cam
        rt = FlightRuntime(
            ap, camera, mission.limits, flightlog, runtime_cfg, T_body_cam=T_body_cam
        )
        log_clock[0] = rt.now

        def on_progress(**kw: Any) -> None:
            t = ap.telemetry()
            kw.setdefault("t_s", rt.now())
            kw.update(
                mode=t.mode,
                height_m=float(t.height_m) if math.isfinite(t.height_m) else float("nan"),
                speed_m_s=float((t.v_ned_m_s[:2] ** 2).sum() ** 0.5)
                if math.isfinite(t.v_ned_m_s[0])
                else 0.0,
            )
            progress(**kw)

        ctx = SkillContext(
            rt=rt,
            camera=camera,
            foresight=foresight,
            flightlog=flightlog,
            run=run,
            T_body_cam=T_body_cam,
            seed=opts.seed,
            progress=on_progress,
            foresight_timeout_s=foresight_timeout_s(mission),
        )
        # A full collection over torch/diffusers' objects can hold the GIL for 0.3-0.7 s:
        # freeze what start-up allocated so the setpoint stream is never starved. No
        # collection first (it would block the loop as long): the heap was collected before
        # the loop started, and the little cyclic garbage made since stays (298 objects in
        # a take-off-and-land).
        gc.freeze()
        loop = asyncio.get_running_loop()
        loop.add_signal_handler(signal.SIGINT, rt.abort, "SIGINT: hold, then land")
        try:
            with LiveDisplay(progress):
                report = await rt.run(lambda rt: run_mission(mission, ctx))
        finally:
            loop.remove_signal_handler(signal.SIGINT)
        flightlog.event("mission ended", ok=report.ok, failure=report.failure)
        return {
            "ok": report.ok,
            "report": report.to_json(),
            "faults": [str(f) for f in rt.faults],
            "setpoints_sent": rt.stream.sent,
            **_frame_clock_report(clock, rt),
        }, (EXIT_OK if report.ok else EXIT_FAILED)
    except LinkLost as e:
        flightlog.fault(f"link lost: {e}")
        return {"ok": False, "failure": str(e)}, EXIT_LINK_LOST
    except (AutopilotError, TimeoutError, RuntimeError, ValueError, KeyError) as e:
        flightlog.fault(f"{type(e).__name__}: {e}")
        log.error("mission failed: %s: %s", type(e).__name__, e)
        return {"ok": False, "failure": f"{type(e).__name__}: {e}"}, EXIT_FAILED
    finally:
        for part in (foresight, camera):
            if part is not None:
                try:
                    await part.close()
                except Exception:  # closing must not hide the flight's result
                    log.debug("close failed", exc_info=True)
        await ap.close()
        if session is not None:
            await asyncio.to_thread(session.close)
        await asyncio.to_thread(flightlog.close)  # drains the writer thread, fsyncs


def _frame_clock_report(clock: Any, rt: Any) -> dict[str, Any]:
    """How well a deterministic flight kept to its frames (all zero: reproducible)."""
    from i2s_flight.frame_clock import DeterministicClock

    if not isinstance(clock, DeterministicClock):
        return {}
    return {
        "frame_clock": {
            "frames": clock.frames.ticks,
            "unsettled": clock.frames.unsettled,
            "telemetry_sync_misses": rt.telemetry_sync_misses,
        }
    }


def main(argv: list[str] | None = None) -> int:  # pragma: no cover - thin
    return fly(FlyOptions(path=Path((argv or sys.argv[1:])[0])))
