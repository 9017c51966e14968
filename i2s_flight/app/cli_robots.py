"""``i2s-flight agent xarm``, ``keys mavlink``, ``certs make``: the arm agent and the secrets."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

agent_app = typer.Typer(
    help="Robot agents: run an arm (simulated or real) on Zenoh for the core to drive.",
    no_args_is_help=True,
)


@agent_app.command("xarm")
def agent_xarm(
    sim: Annotated[bool, typer.Option("--sim", help="The PyBullet xArm6 (XArmSim).")] = False,
    ip: Annotated[
        str | None, typer.Option(help="A real xArm controller's address (xarm-python-sdk).")
    ] = None,
    task: Annotated[str, typer.Option(help="Sim: the first episode's reach task.")] = "red_cube",
    seed: Annotated[int, typer.Option(help="Sim: the first episode's world seed.")] = 0,
    size: Annotated[int, typer.Option(help="Image width = height, px.")] = 128,
    listen: Annotated[
        list[str] | None,
        typer.Option(help="Zenoh endpoint to listen on, repeatable (default tcp/127.0.0.1:7460)."),
    ] = None,
    connect: Annotated[
        list[str] | None, typer.Option(help="Zenoh endpoint to connect to, repeatable.")
    ] = None,
    clock: Annotated[
        str | None,
        typer.Option(help="lockstep (sim default: waits for the core's acks) or realtime."),
    ] = None,
    robot: Annotated[
        str, typer.Option(help="Robot name in the Zenoh keys i2s/<robot>/...")
    ] = "xarm",
    rate: Annotated[float, typer.Option(help="Agent ticks per second (agent clock).")] = 30.0,
    max_linear: Annotated[float, typer.Option(help="Wrist-camera speed limit, m/s.")] = 0.15,
    max_angular: Annotated[float, typer.Option(help="Wrist-camera turn-rate limit, rad/s.")] = 0.5,
    workspace: Annotated[
        str | None,
        typer.Option(help="Wrist-camera box in the base frame, m: xmin,ymin,zmin,xmax,ymax,zmax."),
    ] = None,
    cmd_timeout: Annotated[
        float, typer.Option(help="Stop when no valid twist came for this long, s.")
    ] = 0.3,
    overhead_every: Annotated[
        int, typer.Option(help="Publish the overhead frame every N ticks.")
    ] = 1,
    wrist_camera: Annotated[
        str, typer.Option(help="Real arm: the wrist camera (V4L2 index, URL, pipeline).")
    ] = "0",
    overhead_camera: Annotated[
        str | None, typer.Option(help="Real arm: an overhead camera (none by default).")
    ] = None,
    camera_vfov: Annotated[
        float, typer.Option(help="Real arm: cameras' vertical field of view, deg.")
    ] = 60.0,
    tool_cam: Annotated[
        str | None,
        typer.Option(help="Real arm: T_tool_cam as x,y,z,roll,pitch,yaw (m, deg; hand-eye)."),
    ] = None,
    gripper: Annotated[bool, typer.Option(help="Real arm: drive the xArm Gripper.")] = False,
    parent_pid: Annotated[
        int | None, typer.Option(help="Stop when this process is gone (embedded use).")
    ] = None,
    security: Annotated[
        Path | None,
        typer.Option(help="Security YAML: Zenoh TLS / mTLS and access control (docs/security.md)."),
    ] = None,
    insecure: Annotated[
        bool,
        typer.Option("--insecure", help="Allow a plaintext --listen endpoint off loopback."),
    ] = False,
    no_privileged: Annotated[
        bool,
        typer.Option(
            "--no-privileged",
            help="Simulator: no renders at other poses and frames without the true pose, "
            "as a real arm (a learned foresight flies so).",
        ),
    ] = False,
) -> None:
    """Run an xArm agent: cameras, state and judge out; twists, gripper and acks in."""
    from manipulation.agent_runner import options_from_cli, run_agent

    try:
        opts = options_from_cli(
            sim=sim, ip=ip, task=task, seed=seed, size=size, listen=listen or [],
            connect=connect or [], clock=clock, robot=robot, rate_hz=rate,
            max_linear=max_linear, max_angular=max_angular, workspace=workspace,
            cmd_timeout=cmd_timeout, overhead_every=overhead_every,
            wrist_camera=wrist_camera, overhead_camera=overhead_camera,
            camera_vfov=camera_vfov, tool_cam=tool_cam, gripper=gripper, parent_pid=parent_pid,
            security=None if security is None else str(security), insecure=insecure,
            privileged=not no_privileged,
        )  # fmt: skip
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None
    raise typer.Exit(run_agent(opts))


keys_app = typer.Typer(help="Make secret keys.", no_args_is_help=True)


@keys_app.command("mavlink")
def keys_mavlink(
    out: Annotated[Path, typer.Option(help="Key file to create (mode 0600, 64 hex characters).")],
    force: Annotated[bool, typer.Option("--force", help="Overwrite an existing key file.")] = False,
) -> None:
    """A new random MAVLink 2 signing key (32 bytes from the OS's CSPRNG)."""
    from i2s_flight.autopilot.signing import SigningKeyError, write_key_file

    try:
        key = write_key_file(out, overwrite=force)
    except SigningKeyError as e:
        typer.echo(str(e), err=True)
        raise typer.Exit(2) from None
    typer.echo(f"wrote {out} (mode 0600, key fingerprint {key.fingerprint})")


certs_app = typer.Typer(
    help="Test certificates for Zenoh TLS / mutual TLS (docs/security.md).", no_args_is_help=True
)


@certs_app.command("make")
def certs_make(
    out: Annotated[Path, typer.Option(help="Folder for ca.pem/ca.key and NAME.pem/NAME.key.")],
    names: Annotated[
        str, typer.Option(help="Comma-separated identities; each certificate's CN is its name.")
    ] = "core,agent,sitl,foresight",
    host: Annotated[
        list[str] | None,
        typer.Option(help="More SAN host names / IPs beside localhost, 127.0.0.1, ::1."),
    ] = None,
    days: Annotated[int, typer.Option(help="Validity, days.")] = 365,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace existing files.")] = False,
) -> None:
    """Make a test CA and one certificate + key (0600) per name, plus a security YAML per
    name (security-NAME.yaml) for --security."""
    from i2s_flight.link.certs import make_certs, write_security_files

    try:
        made = make_certs(
            out, [n.strip() for n in names.split(",") if n.strip()], hosts=host or [],
            days=days, overwrite=overwrite,
        )  # fmt: skip
        written = write_security_files(made, out, overwrite=overwrite)
    except (ValueError, FileExistsError, RuntimeError) as e:
        typer.echo(f"certs make: {e}", err=True)
        raise typer.Exit(2) from None
    typer.echo(f"CA: {made.ca.cert} (key {made.ca.key}: keep it off the vehicle)")
    for name, files in made.identities.items():
        typer.echo(f"{name}: {files.cert} {files.key}  security: {written[name]}")


def register(app: typer.Typer) -> None:
    """Add these commands to the ``i2s-flight`` app, in help order."""
    app.add_typer(agent_app, name="agent")
    app.add_typer(keys_app, name="keys")
    app.add_typer(certs_app, name="certs")
