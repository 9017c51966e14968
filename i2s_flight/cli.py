"""``i2s-flight``: the front door. Each subcommand imports its module lazily so a
companion computer without PyBullet, torch or diffusers can still fly."""

from __future__ import annotations

import logging
from enum import Enum
from pathlib import Path
from typing import Annotated

import typer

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
def _root(verbose: Annotated[bool, typer.Option("--verbose", "-v", help="Debug logging.")] = False) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
    )


@app.command()
def sitl(
    world: Annotated[str, typer.Option(help="World name: plain or door.")] = "door",
    seed: Annotated[int, typer.Option(help="Scene seed: same seed, same images.")] = 0,
    lockstep: Annotated[bool, typer.Option(help="Run as fast as the controller answers each frame.")] = False,
    speed: Annotated[float, typer.Option(help="Real-time speed factor (ignored with --lockstep).")] = 1.0,
    autopilot: Annotated[Autopilot, typer.Option(help="MAVLink dialect to impersonate.")] = Autopilot.px4,
    instance: Annotated[int, typer.Option(help="PX4 SITL instance: offsets every MAVLink port.")] = 0,
    zenoh: Annotated[str, typer.Option(help="Zenoh endpoint to listen on ('none' to disable).")] = "tcp/127.0.0.1:7447",
    no_camera: Annotated[bool, typer.Option("--no-camera", help="Do not render the camera.")] = False,
    camera_size: Annotated[str, typer.Option(help="Camera image size WxH.")] = "256x256",
    camera_rate: Annotated[float, typer.Option(help="Camera frame rate, Hz (sim time).")] = 30.0,
    camera_pitch_deg: Annotated[float, typer.Option(help="Camera mount pitch up from level, degrees.")] = 0.0,
    gui: Annotated[bool, typer.Option(help="Open the PyBullet GUI (needs a display).")] = False,
    record: Annotated[Path | None, typer.Option(help="Write the judge's JSON record here.")] = None,
) -> None:
    """Run the PyBullet SITL shim: a PX4 (or ArduPilot) vehicle on MAVLink/UDP."""
    from sitl.runner import run_sitl

    raise typer.Exit(
        run_sitl(
            world=world,
            seed=seed,
            lockstep=lockstep,
            speed=speed,
            autopilot=autopilot.value,
            instance=instance,
            zenoh_endpoint=None if zenoh == "none" else zenoh,
            camera=None if no_camera else _camera_args(camera_size, camera_rate, camera_pitch_deg),
            gui=gui,
            record=record,
        )
    )


@app.command()
def mission(
    path: Annotated[Path, typer.Argument(help="Mission YAML, e.g. mission_skills/missions/door_cross.yaml.")],
    connect: Annotated[
        str | None, typer.Option(help="Vehicle URL (udpin://0.0.0.0:14540, serial:///dev/ttyACM0:921600, tcpout://host:5760); default: the mission's, or the embedded SITL.")
    ] = None,
    seed: Annotated[int, typer.Option(help="Scene seed of the embedded SITL; seeds the controller too.")] = 0,
    foresight: Annotated[str | None, typer.Option(help="Override the mission's foresight backend (oracle, final-image, ...).")] = None,
    autopilot: Annotated[str | None, typer.Option(help="Autopilot backend: mavlink (pymavlink) or mavsdk.")] = None,
    controller: Annotated[str | None, typer.Option(help="Override the servo controller (rtvs, ibvs, lm, photometric, cam-axis).")] = None,
    sitl_autopilot: Annotated[Autopilot, typer.Option(help="Dialect of the embedded SITL.")] = Autopilot.px4,
    out: Annotated[Path, typer.Option(help="Where run folders go.")] = Path("runs"),
    no_live: Annotated[bool, typer.Option("--no-live", help="Plain progress lines instead of the live display.")] = False,
    no_plots: Annotated[bool, typer.Option("--no-plots", help="Skip the plots.")] = False,
) -> None:
    """Fly a mission: takeoff, imagine-and-servo, hard-coded skills, land. Without a vehicle
    connection it starts the embedded SITL (door world) and flies there."""
    from mission_skills.fly import FlyOptions, fly

    raise typer.Exit(
        fly(
            FlyOptions(
                path=path, connect=connect, seed=seed, foresight=foresight, autopilot=autopilot,
                controller=controller, sitl_autopilot=sitl_autopilot.value, out=out,
                live=not no_live, plots=not no_plots,
            )
        )
    )


def _camera_args(size: str, rate_hz: float, pitch_up_deg: float) -> dict[str, float]:
    try:
        w, h = (int(x) for x in size.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(f"--camera-size: expected WxH such as 256x256, got {size!r}") from None
    return {"width": w, "height": h, "rate_hz": rate_hz, "pitch_up_deg": pitch_up_deg}


def main() -> None:
    app()


if __name__ == "__main__":
    main()
