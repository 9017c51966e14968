"""``i2s-flight``: the front door. Each subcommand imports its module lazily so a
companion computer without PyBullet, torch or diffusers can still fly."""

from __future__ import annotations

import re
from enum import Enum
from pathlib import Path
from typing import Annotated, Any

import typer
from typer.core import TyperOption

from i2s_flight.app import cli_data, cli_learn, cli_robots
from i2s_flight.app.console import setup_logging

_display_type_rich = TyperOption.display_type_rich


def _no_type_for_flags(self: TyperOption, ctx: Any) -> Any:
    """A flag takes no value: typer 0.29's help shows ``<bool>`` beside it as if it did
    (issue 18). One place for every subcommand's flags, --help included."""
    return None if self.is_flag else _display_type_rich(self, ctx)


TyperOption.display_type_rich = _no_type_for_flags  # type: ignore[method-assign]

app = typer.Typer(
    name="i2s-flight",
    help="Imagine2Servo visual-servoing flight stack.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


class Autopilot(str, Enum):
    px4 = "px4"
    ardupilot = "ardupilot"


@app.callback()
def _root(
    verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging.")] = False,
) -> None:
    setup_logging(verbose)


@app.command()
def sitl(
    world: Annotated[
        str,
        typer.Option(
            help="World name: door (paper difficulty, a drawn start pose), door-easy (the "
            "door straight ahead) or plain."
        ),
    ] = "door",
    seed: Annotated[int, typer.Option(help="Scene seed: same seed, same images.")] = 0,
    lockstep: Annotated[
        bool, typer.Option(help="Run as fast as the controller answers each frame.")
    ] = False,
    speed: Annotated[
        float, typer.Option(help="Real-time speed factor (ignored with --lockstep).")
    ] = 1.0,
    deterministic: Annotated[
        bool,
        typer.Option(
            "--deterministic",
            help="Deterministic lockstep (implies --lockstep): every frame waits for its ack "
            "and the state at each frame goes out before it, so a seed flies the same flight.",
        ),
    ] = False,
    autopilot: Annotated[
        Autopilot, typer.Option(help="MAVLink dialect to impersonate.")
    ] = Autopilot.px4,
    instance: Annotated[
        int, typer.Option(help="PX4 SITL instance: offsets every MAVLink port.")
    ] = 0,
    zenoh: Annotated[
        str, typer.Option(help="Zenoh endpoint to listen on ('none' to disable).")
    ] = "tcp/127.0.0.1:7447",
    no_camera: Annotated[
        bool, typer.Option("--no-camera", help="Do not render the camera.")
    ] = False,
    camera_size: Annotated[str, typer.Option(help="Camera image size WxH.")] = "256x256",
    camera_rate: Annotated[float, typer.Option(help="Camera frame rate, Hz (sim time).")] = 30.0,
    camera_pitch_deg: Annotated[
        float, typer.Option(help="Camera mount pitch up from level, degrees.")
    ] = 0.0,
    gui: Annotated[bool, typer.Option(help="Open the PyBullet GUI (needs a display).")] = False,
    record: Annotated[Path | None, typer.Option(help="Write the judge's JSON record here.")] = None,
    parent_pid: Annotated[
        int | None, typer.Option(help="Stop when this process is gone (embedded use).")
    ] = None,
    mavlink_key_file: Annotated[
        Path | None,
        typer.Option(help="MAVLink 2 signing key file (mode 0600): sign, refuse unsigned."),
    ] = None,
    mavlink_key_env: Annotated[
        str | None,
        typer.Option(
            help="Environment variable holding the signing key (hex), e.g. I2S_MAVLINK_KEY."
        ),
    ] = None,
    allow_setup_signing: Annotated[
        bool,
        typer.Option(
            "--allow-setup-signing",
            help="Obey SETUP_SIGNING (PX4: USB only); a key set so is written to --mavlink-key-file.",
        ),
    ] = False,
    no_privileged: Annotated[
        bool,
        typer.Option(
            "--no-privileged",
            help="Camera and MAVLink only: no true pose in frames, no render/world/true-state "
            "queries (what a real vehicle gives; learned foresights fly so).",
        ),
    ] = False,
    ideal: Annotated[
        bool,
        typer.Option(
            "--ideal",
            help="An exact vehicle: no pre-arm phase, home fixed, every stream unasked "
            "(the real autopilots are strict; docs/sitl.md).",
        ),
    ] = False,
    prearm_s: Annotated[
        float | None,
        typer.Option(
            "--prearm-s", min=0.0, help="Pre-arm time after boot, sim s (default: from the seed)."
        ),
    ] = None,
) -> None:
    """Run the PyBullet SITL shim: a PX4 (or ArduPilot) vehicle on MAVLink/UDP."""
    from sitl.runner import run_sitl

    raise typer.Exit(
        run_sitl(
            world=world,
            seed=seed,
            lockstep=lockstep or deterministic,
            speed=speed,
            deterministic=deterministic,
            autopilot=autopilot.value,
            instance=instance,
            zenoh_endpoint=None if zenoh == "none" else zenoh,
            camera=None if no_camera else _camera_args(camera_size, camera_rate, camera_pitch_deg),
            gui=gui,
            record=record,
            parent_pid=parent_pid,
            mavlink_key_file=mavlink_key_file,
            mavlink_key_env=mavlink_key_env,
            allow_setup_signing=allow_setup_signing,
            privileged=not no_privileged,
            ideal=ideal,
            prearm_s=prearm_s,
        )
    )


@app.command()
def mission(
    path: Annotated[
        Path, typer.Argument(help="Mission YAML, e.g. mission_skills/missions/door_cross.yaml.")
    ],
    connect: Annotated[
        str | None,
        typer.Option(
            help="Vehicle URL (udpin://0.0.0.0:14540, serial:///dev/ttyACM0:921600, tcpout://host:5760); default: the mission's, or the embedded SITL."
        ),
    ] = None,
    seed: Annotated[
        int, typer.Option(help="Scene seed of the embedded SITL; seeds the controller too.")
    ] = 0,
    world: Annotated[
        str | None,
        typer.Option(
            help="World of the embedded SITL, over the mission's sim.world (default door): "
            "door (paper difficulty: a start pose drawn from the seed), door-easy (the door "
            "straight ahead) or plain (a ground plane; no goal, so the steps decide success)."
        ),
    ] = None,
    foresight: Annotated[
        str | None,
        typer.Option(help="Override the mission's foresight backend (oracle, final-image, ...)."),
    ] = None,
    autopilot: Annotated[
        str | None, typer.Option(help="Autopilot backend: mavlink (pymavlink) or mavsdk.")
    ] = None,
    controller: Annotated[
        str | None,
        typer.Option(help="Override the servo controller (rtvs, ibvs, lm, photometric, cam-axis)."),
    ] = None,
    sitl_autopilot: Annotated[
        Autopilot, typer.Option(help="Dialect of the embedded SITL.")
    ] = Autopilot.px4,
    out: Annotated[Path, typer.Option(help="Where run folders go.")] = Path("runs"),
    no_live: Annotated[
        bool, typer.Option("--no-live", help="Plain progress lines instead of the live display.")
    ] = False,
    no_plots: Annotated[bool, typer.Option("--no-plots", help="Skip the plots.")] = False,
    deterministic: Annotated[
        bool,
        typer.Option(
            "--deterministic",
            help="Embedded SITL only: the whole flight on the simulator's frames, so the "
            "same seed flies the same flight on any machine (what `eval door` uses).",
        ),
    ] = False,
    live_view: Annotated[
        bool,
        typer.Option(
            "--view",
            help="Serve the flight's recording live in Rerun's web viewer (loopback) and "
            "print the address to open.",
        ),
    ] = False,
    view_host: Annotated[
        str, typer.Option(help="--view: where it listens; loopback only (no TLS).")
    ] = "127.0.0.1",
    view_port: Annotated[int, typer.Option(help="--view: the web viewer's port.")] = 9090,
    no_record: Annotated[
        bool, typer.Option("--no-record", help="Write no flight.rrd (the Rerun recording).")
    ] = False,
) -> None:
    """Fly a mission: takeoff, imagine-and-servo, hard-coded skills, land. Without a vehicle
    connection it starts the embedded SITL (the mission's sim.world, default door) and flies there."""
    from i2s_flight.app.flier import FlyOptions
    from i2s_flight.app.fly import fly

    raise typer.Exit(
        fly(
            FlyOptions(
                path=path,
                connect=connect,
                seed=seed,
                world=world,
                foresight=foresight,
                autopilot=autopilot,
                controller=controller,
                sitl_autopilot=sitl_autopilot.value,
                out=out,
                live=not no_live,
                plots=not no_plots,
                deterministic=deterministic,
                record=not no_record,
                view=live_view,
                view_host=view_host,
                view_port=view_port,
            )
        )
    )


# The other command groups, each in its own module, registered in help order.
cli_data.register(app)
cli_learn.register(app)
cli_robots.register(app)


def _camera_args(size: str, rate_hz: float, pitch_up_deg: float) -> dict[str, float]:
    try:
        w, h = (int(x) for x in size.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(
            f"--camera-size: expected WxH such as 256x256, got {size!r}"
        ) from None
    return {"width": w, "height": h, "rate_hz": rate_hz, "pitch_up_deg": pitch_up_deg}


def _add_view() -> None:
    from i2s_flight.app.view import view  # light: it imports rerun when it runs

    app.command("view")(view)


_add_view()


def _add_eval() -> None:
    from evaluation.cli import eval_app  # light: the commands import their work lazily

    app.add_typer(eval_app, name="eval")


_add_eval()


def main(argv: list[str] | None = None) -> None:
    """The ``i2s-flight`` entry point: run the command, then exit hard.

    A usage error (an unknown option, a value of the wrong type) is one line on stderr
    naming the command, the option and the value, exit 2, instead of click's boxed
    usage panel.

    Zenoh's Python binding can leave non-daemon callback threads behind after its session
    is closed, and the interpreter's shutdown waits for them forever: a simulator or agent
    whose parent is gone would linger. So once the command has finished (its own cleanup
    done), flush and leave with its exit code without waiting for stray threads.
    """
    import logging
    import os
    import sys

    usage_error, click_exception = _click_errors()
    args = sys.argv[1:] if argv is None else list(argv)
    try:
        rv = app(args, prog_name="i2s-flight", standalone_mode=False)
        code = rv if isinstance(rv, int) else 0  # typer.Exit(n) comes back as n
    except usage_error as e:
        if type(e).__name__ == "NoArgsIsHelpError":  # `i2s-flight` alone: the help
            if e.format_message().strip():  # (rich printed it already)
                e.show()
        else:
            print(usage_error_line(e, args), file=sys.stderr)
        code = e.exit_code
    except click_exception as e:
        e.show()
        code = e.exit_code
    except typer.Abort:
        print("Aborted!", file=sys.stderr)
        code = 1
    except ModuleNotFoundError as e:  # an optional extra's package: say which extra
        line = missing_extra_line(e, _command_path(args))
        if line is None:
            raise
        print(line, file=sys.stderr)
        code = 2
    except SystemExit as e:
        if e.code is None or isinstance(e.code, int):
            code = e.code or 0
        else:
            print(e.code, file=sys.stderr)
            code = 1
    logging.shutdown()
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


def usage_error_line(e: Any, args: list[str]) -> str:
    """``i2s-flight mission: Invalid value for '--seed': ... (got 'abc'); see ... --help``:
    the value quoted from the command line when the message does not already say it."""
    command = e.ctx.command_path if e.ctx is not None else "i2s-flight"
    message = " ".join(e.format_message().split()).rstrip(".")
    param: Any = getattr(e, "param", None)
    if getattr(param, "param_type_name", None) == "option":
        given = _given(args, param.opts + param.secondary_opts)
        if given is not None and repr(given) not in message:
            message = f"{message} (got {given!r})"
    return f"{command}: {message}; see {command} --help"


# Import names whose distribution is spelt otherwise (the rest: the same name).
_DISTRIBUTIONS = {"xarm": "xarm-python-sdk"}


def missing_extra_line(e: ModuleNotFoundError, command: str) -> str | None:
    """``i2s-flight train-foresight: diffusers is not installed; it comes with the ml extra:
    pip install -e '.[ml]'``, from the extras the installed i2s-flight declares (its
    pyproject); None when the module belongs to no extra."""
    from importlib import metadata

    module = (e.name or "").split(".")[0]
    dist = _DISTRIBUTIONS.get(module, module)
    try:
        requires = metadata.requires("i2s-flight") or []
    except metadata.PackageNotFoundError:
        return None
    extras = []
    for req in requires:
        marker = re.search(r"extra\s*==\s*[\"']([^\"']+)[\"']", req)
        if marker and _normal(req) == _normal(dist):
            extras.append(marker.group(1))
    if not extras:
        return None
    extra = next((x for x in extras if x != "dev"), extras[0])
    # pip would pull torch's default (CUDA, several GB) build for an extra that needs it.
    needs_torch = any(
        _normal(req) == "torch" and re.search(rf"extra\s*==\s*[\"']{extra}[\"']", req)
        for req in requires
    )
    torch = " (torch first, the CPU or CUDA build you want: see the README)" if needs_torch else ""
    return (
        f"{command}: {module} is not installed; it comes with the {extra} extra: "
        f"pip install -e '.[{extra}]'{torch}"
    )


def _normal(name: str) -> str:
    return re.sub(r"[-_.]+", "-", re.split(r"[<>=!~;\[ ]", name, maxsplit=1)[0]).lower()


def _command_path(args: list[str]) -> str:
    """``i2s-flight dataset door`` from the command line (options skipped)."""
    command = typer.main.get_command(app)
    path = ["i2s-flight"]
    for arg in args:
        if arg.startswith("-"):
            continue
        sub = getattr(command, "commands", {}).get(arg)
        if sub is None:
            break
        path.append(arg)
        command = sub
    return " ".join(path)


def _click_errors() -> tuple[Any, Any]:
    """The UsageError and ClickException classes typer raises (click's, or from typer 0.26
    on its vendored copy of click), found from the public ``typer.BadParameter``."""
    bases = {cls.__name__: cls for cls in typer.BadParameter.__mro__}
    return bases["UsageError"], bases["ClickException"]


def _given(args: list[str], opts: list[str]) -> str | None:
    """The last value given on the command line for an option spelt as any of ``opts``."""
    value = None
    for i, arg in enumerate(args):
        name, eq, text = arg.partition("=")
        if name in opts:
            value = text if eq else (args[i + 1] if i + 1 < len(args) else None)
    return value


if __name__ == "__main__":
    main()
