"""``i2s-flight mission reach_<task>.yaml``: an arm mission, the way :mod:`i2s_flight.app.fly`
flies a drone's.

1. Check the backend names (foresight, controller) before anything connects; exit 2.
2. With ``robot.connection: sim`` (and no ``--connect``) start the simulated agent in its
   own process (:mod:`i2s_flight.app.embedded_agent`); else connect to the agent's
   endpoint (``tcp/HOST:PORT``, or ``tls/HOST:PORT`` with ``robot.security``: TLS, mutual
   TLS and the access control of docs/security.md).
3. Wait for the agent's state. A simulator (it answers the ``world`` query) is reset to
   the task and the seed: one agent process serves many episodes.
4. Cameras, foresight, :class:`~i2s_flight.app.arm_runtime.ArmRuntime`; run the steps;
   SIGINT -> stop.
5. The run folder (flight.jsonl, subgoal/reached images, plots, summary.json). Exit 0 when
   the steps succeeded and, in the simulator, its judge said ``reached`` right after the
   ``imagine_servo`` step (the paper's test: 3 cm, 0.03, no collision); 1 otherwise,
   2 invalid, 3 link lost (no arm state).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import time
from typing import Any

from rich.console import Console

from i2s_flight.app.flier import (
    EXIT_FAILED,
    EXIT_INVALID,
    EXIT_LINK_LOST,
    EXIT_OK,
    FlyOptions,
    LiveDisplay,
    Progress,
    check_servo_names,
    foresight_timeout_s,
    invalid,
    needs_privileged,
)
from mission_skills.schema_arm import SIM_CONNECTION, ArmMission, agent_connection_problem

log = logging.getLogger(__name__)

REACHED = "reached"
SERVO_SKILL = "imagine_servo"


def fly_arm(mission: ArmMission, opts: FlyOptions, console: Console) -> int:
    # 1. Names, before any process starts.
    connection = opts.connect or mission.robot.connection
    task = opts.task or mission.robot.task
    try:
        if opts.connect is not None and (problem := agent_connection_problem(opts.connect)):
            raise ValueError(f"--connect {opts.connect!r}: {problem}")
        check_servo_names(mission, opts)
        if connection == SIM_CONNECTION and task is None:
            raise ValueError("robot.connection: sim needs a task (robot.task or --task)")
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
    agent = None
    result: dict[str, Any]
    try:
        # 2. The agent.
        if connection == SIM_CONNECTION:
            from i2s_flight.app.embedded_agent import EmbeddedAgent, agent_options

            assert task is not None
            privileged = needs_privileged(mission, opts)
            agent = EmbeddedAgent(agent_options(mission, task, opts.seed, privileged))
            console.print(
                f"starting the simulated arm agent ({task}, seed {opts.seed}, {mission.robot.clock}"
                f"{'' if privileged else '; cameras only, no renders or true poses'})"
            )
            agent.start()
            connection = agent.zenoh_endpoint
        progress = Progress(console, opts.live)
        result, code = asyncio.run(
            fly_arm_async(mission, opts, connection, task, run, progress, recorder)
        )
    except RuntimeError as e:  # the agent did not start
        result, code = {"ok": False, "failure": str(e)}, EXIT_FAILED
    finally:
        if agent is not None:
            agent.stop()
    result["recording"] = close_recording(recorder)
    summary: dict[str, Any] = {
        "mission": mission.name,
        "kind": mission.kind,
        "file": str(opts.path),
        "connection": connection,
        "task": task,
        "seed": opts.seed,
        "run_dir": str(run.path),
        "foresight": opts.foresight or (mission.foresight.backend if mission.foresight else None),
        "controller": opts.controller,
        # Whether the embedded agent served its privileged outputs (renders, true poses).
        "sim_privileged": agent.options.privileged if agent is not None else None,
        **result,
    }
    # 5. The outcome: the judge after the servo step (simulator), or the steps' result.
    judge = servo_judge(summary)
    if summary.get("simulated"):
        summary["judge"] = judge
        summary["outcome"] = judge.get("status", "unknown") if judge else "unknown"
        if code == EXIT_OK and summary["outcome"] != REACHED:
            code = EXIT_FAILED
    else:
        summary["outcome"] = "completed" if code == EXIT_OK else "failed"
    summary["exit_code"] = code
    run.write_summary(summary)
    if opts.plots:
        try:
            plot_run(run)
        except Exception as e:  # plots are a convenience; never fail a run on them
            log.warning("plots failed: %s", e)
    colour = "green" if code == EXIT_OK else "red"
    console.print(
        f"[{colour}]mission {mission.name}: {summary['outcome']} (exit {code})[/{colour}]  {run.path}"
    )
    return code


def servo_judge(summary: dict[str, Any]) -> dict[str, Any] | None:
    """The judge's verdict noted right after the (last) imagine_servo step, if any."""
    steps = summary.get("report", {}).get("steps", [])
    judged = [s.get("judge") for s in steps if s.get("skill") == SERVO_SKILL and s.get("judge")]
    return dict(judged[-1]) if judged else None


async def _wait_state(link: Any, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while link.state() is None:
        if time.monotonic() > deadline:
            raise TimeoutError(
                f"no arm state on {link.state_key} within {timeout_s:g} s: is the agent "
                "running, and is robot.name its robot name?"
            )
        await asyncio.sleep(0.02)


async def fly_arm_async(
    mission: ArmMission,
    opts: FlyOptions,
    endpoint: str,
    task: str | None,
    run: Any,
    progress: Progress,
    recorder: Any = None,
) -> tuple[dict[str, Any], int]:
    """Steps 3-4 of the module docstring against the agent at ``endpoint``."""
    from i2s_flight.app.arm_runtime import ArmRuntime
    from i2s_flight.app.runner import run_mission
    from i2s_flight.app.runtime import LinkLost
    from i2s_flight.app.wiring import ArmEnv, build_arm_cameras, build_foresight
    from i2s_flight.foresight.base import warm_up
    from i2s_flight.link.config import ZenohSettings, open_session
    from i2s_flight.link.security import load_security
    from i2s_flight.robot.arm_link import AgentQueryError, ArmLink
    from mission_skills.skill import SkillContext

    clock: list[Any] = [None]  # the log runs on the agent's clock once connected
    flightlog = run.open_log(clock=lambda: clock[0]() if clock[0] else 0.0)
    if recorder is not None:
        recorder.attach(flightlog, run)
    session = link = wrist = overhead = foresight = None
    try:
        # 3. The agent; a simulator starts the episode.
        security = load_security(mission.robot.security)  # checked when the mission loaded
        settings = ZenohSettings(connect=(endpoint,), extra=security.entries())
        session = await asyncio.to_thread(open_session, settings)
        probe = ArmLink(session, mission.robot.name)
        world = await asyncio.to_thread(probe.world, 3.0)  # a simulator answers even while
        simulated = world is not None  # it waits for an ack: queries are served meanwhile
        link = ArmLink(
            session, mission.robot.name, lockstep=simulated and mission.robot.clock == "lockstep"
        ).open()
        env = ArmEnv(
            session=session,
            robot=mission.robot.name,
            simulated=simulated,
            lockstep=simulated and mission.robot.clock == "lockstep",
        )
        # 4. Cameras (before a reset, to see the new episode's first frame), foresight,
        #    runtime; the steps.
        wrist, overhead = build_arm_cameras(mission, env)
        if recorder is not None and wrist is not None:
            wrist = recorder.tee(wrist)  # every k-th wrist frame into the recording
        for cam in (wrist, overhead):
            if cam is not None:
                await cam.start()
        first_frame = 0
        if simulated and task is not None:
            world = await asyncio.to_thread(link.reset, task, opts.seed)
            first_frame = int(world.get("first_frame_index", 0))
            if env.lockstep and first_frame > 0:
                # The simulator still waits for the ack of the last frame before the reset
                # (the previous run's core is gone): release it at once.
                link.ack(first_frame - 1)
        await _wait_state(link, mission.robot.connect_timeout_s)
        flightlog.event("connected", endpoint=endpoint, simulated=simulated, world=world)
        foresight = await asyncio.to_thread(build_foresight, mission, env, opts.foresight)
        if foresight is not None:
            await warm_up(foresight)  # weights load on the ground, not in the first subgoal
        rt = ArmRuntime(
            link,
            wrist,
            mission.limits,
            overhead=overhead,
            flightlog=flightlog,
            lockstep=env.lockstep,
            first_frame_index=first_frame,
        )
        clock[0] = rt.now

        def on_progress(**kw: Any) -> None:
            kw.setdefault("t_s", rt.now())
            kw.setdefault("mode", "lockstep" if env.lockstep else "realtime")
            progress(**kw)

        ctx = SkillContext(
            rt=rt,
            camera=wrist,
            foresight=foresight,
            flightlog=flightlog,
            run=run,
            seed=opts.seed,
            progress=on_progress,
            foresight_timeout_s=foresight_timeout_s(mission),
        )
        loop = asyncio.get_running_loop()
        with contextlib.suppress(ValueError, RuntimeError):  # not the main thread: no SIGINT
            loop.add_signal_handler(signal.SIGINT, rt.abort, "SIGINT: stop")
        try:
            with LiveDisplay(progress):
                report = await rt.run(lambda rt: run_mission(mission, ctx))
        finally:
            with contextlib.suppress(ValueError, RuntimeError):
                loop.remove_signal_handler(signal.SIGINT)
        flightlog.event("mission ended", ok=report.ok, failure=report.failure)
        return {
            "ok": report.ok,
            "simulated": simulated,
            "world": world,
            "report": report.to_json(),
            "faults": [str(f) for f in rt.faults],
            "setpoints_sent": rt.stream.sent,
        }, (EXIT_OK if report.ok else EXIT_FAILED)
    except LinkLost as e:
        flightlog.fault(f"link lost: {e}")
        return {"ok": False, "failure": str(e)}, EXIT_LINK_LOST
    except (AgentQueryError, TimeoutError, RuntimeError, ValueError, KeyError) as e:
        flightlog.fault(f"{type(e).__name__}: {e}")
        log.error("mission failed: %s: %s", type(e).__name__, e)
        return {"ok": False, "failure": f"{type(e).__name__}: {e}"}, EXIT_FAILED
    finally:
        for part in (foresight, wrist, overhead):
            if part is not None:
                try:
                    await part.close()
                except Exception:  # closing must not hide the run's result
                    log.debug("close failed", exc_info=True)
        if link is not None:
            link.close()
        if session is not None:
            await asyncio.to_thread(session.close)
        await asyncio.to_thread(flightlog.close)  # drains the writer thread, fsyncs


__all__ = ["EXIT_INVALID", "fly_arm", "fly_arm_async", "servo_judge"]
