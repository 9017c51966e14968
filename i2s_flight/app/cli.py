"""``i2s-flight``: the front door. Each subcommand imports its module lazily so a
companion computer without PyBullet, torch or diffusers can still fly."""

from __future__ import annotations

import re
from enum import Enum
from pathlib import Path
from typing import Annotated, Any

import typer
from typer.core import TyperOption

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
            )
        )
    )


dataset_app = typer.Typer(
    help="Render foresight datasets and check dataset folders.", no_args_is_help=True
)
app.add_typer(dataset_app, name="dataset")


@dataset_app.command("door")
def dataset_door(
    out: Annotated[Path, typer.Option(help="Dataset folder (new, or one to resume).")],
    episodes: Annotated[int, typer.Option(help="Sequences to render.")] = 720,
    frames: Annotated[int, typer.Option(help="Frames per sequence (paper ablation: 2, 4, 9).")] = 9,
    size: Annotated[int, typer.Option(help="Image width = height, px.")] = 256,
    seed: Annotated[
        int | None, typer.Option(help="World seed of episode 0 (default 0; eval: 1000000).")
    ] = None,
    split: Annotated[
        str, typer.Option(help="train (seeds < 1000000) or eval (seeds >= 1000000).")
    ] = "train",
    jobs: Annotated[int, typer.Option(help="Worker processes.")] = 1,
    world: Annotated[
        str, typer.Option(help="door (paper difficulty, the default) or door-easy.")
    ] = "door",
) -> None:
    """Render door-crossing sequences (docs/datasets.md); rerun to resume."""
    from i2s_flight.datasets import DatasetError
    from sitl.dataset_door import DoorDatasetConfig, generate_door_dataset

    try:
        config = DoorDatasetConfig(
            episodes=episodes, frames=frames, size=size, seed=seed, split=split, world=world
        )
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None
    if jobs < 1:
        raise typer.BadParameter(f"--jobs: need >= 1, got {jobs}")
    try:
        report = generate_door_dataset(out, config, jobs=jobs)
    except DatasetError as e:
        typer.echo(str(e), err=True)
        raise typer.Exit(2) from None
    typer.echo(
        f"{out}: {len(report.generated)} episodes rendered, {len(report.skipped)} already there, "
        f"{report.seconds:.1f} s; complete: {report.complete}"
    )


@dataset_app.command("door-poses")
def dataset_door_poses(
    out: Annotated[Path, typer.Option(help="Dataset folder (new, or one to resume).")],
    seeds: Annotated[int, typer.Option(help="World seeds (rooms).")] = 600,
    seed: Annotated[
        int, typer.Option(help="The first world seed (>= 1000000: a held-out set).")
    ] = 0,
    samples: Annotated[int, typer.Option(help="Poses per room.")] = 24,
    size: Annotated[int, typer.Option(help="Image width = height, px.")] = 64,
    jobs: Annotated[int, typer.Option(help="Worker processes.")] = 1,
) -> None:
    """Views at poses around the expert paths with the warp editor's targets
    (docs/foresight.md); rerun to resume."""
    from sitl.dataset_door_poses import DoorPosesConfig, generate_door_poses

    try:
        config = DoorPosesConfig(seeds=seeds, seed_start=seed, samples=samples, size=size)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None
    if jobs < 1:
        raise typer.BadParameter(f"--jobs: need >= 1, got {jobs}")
    try:
        n = generate_door_poses(out, config, jobs=jobs, progress=typer.echo)
    except ValueError as e:
        typer.echo(str(e), err=True)
        raise typer.Exit(2) from None
    typer.echo(f"{out}: {n} samples")


@dataset_app.command("reach-poses")
def dataset_reach_poses(
    out: Annotated[Path, typer.Option(help="Dataset folder (new, or one to resume).")],
    seeds: Annotated[int, typer.Option(help="World seeds (each with every reach task).")] = 600,
    seed: Annotated[
        int, typer.Option(help="The first world seed (>= 1000000: a held-out set).")
    ] = 0,
    samples: Annotated[int, typer.Option(help="Poses per scene (seed x task).")] = 24,
    size: Annotated[int, typer.Option(help="Image width = height, px.")] = 64,
    jobs: Annotated[int, typer.Option(help="Worker processes.")] = 1,
) -> None:
    """Wrist views at poses around the reach tasks' expert paths with the reach_warp
    editor's targets (docs/foresight.md); rerun to resume."""
    from manipulation.dataset_reach_poses import ReachPosesConfig, generate_reach_poses

    try:
        config = ReachPosesConfig(seeds=seeds, seed_start=seed, samples=samples, size=size)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None
    if jobs < 1:
        raise typer.BadParameter(f"--jobs: need >= 1, got {jobs}")
    try:
        n = generate_reach_poses(out, config, jobs=jobs, progress=typer.echo)
    except ValueError as e:
        typer.echo(str(e), err=True)
        raise typer.Exit(2) from None
    typer.echo(f"{out}: {n} samples")


@dataset_app.command("reach")
def dataset_reach(
    out: Annotated[Path, typer.Option(help="Dataset folder (new, or one to resume).")],
    task: Annotated[str, typer.Option(help="Reach task name, or 'all' (in turn).")] = "all",
    episodes: Annotated[int, typer.Option(help="Sequences to render.")] = 500,
    frames: Annotated[int, typer.Option(help="Frames per sequence.")] = 9,
    size: Annotated[int, typer.Option(help="Image width = height, px.")] = 128,
    seed: Annotated[
        int | None, typer.Option(help="World seed of episode 0 (default 0; eval: 1000000).")
    ] = None,
    split: Annotated[
        str, typer.Option(help="train (seeds < 1000000) or eval (seeds >= 1000000).")
    ] = "train",
) -> None:
    """Render xArm reach sequences, wrist + overhead views (docs/datasets.md); rerun to resume."""
    from i2s_flight.datasets import DatasetError
    from manipulation.dataset_reach import ReachDatasetConfig, generate_reach_dataset

    try:
        config = ReachDatasetConfig(
            task=task, episodes=episodes, frames=frames, size=size, seed=seed, split=split
        )
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None
    try:
        report = generate_reach_dataset(out, config)
    except DatasetError as e:
        typer.echo(str(e), err=True)
        raise typer.Exit(2) from None
    typer.echo(
        f"{out}: {len(report.generated)} episodes rendered, {len(report.skipped)} already there, "
        f"{report.seconds:.1f} s; complete: {report.complete}"
    )


@dataset_app.command("check")
def dataset_check(
    path: Annotated[Path, typer.Argument(help="Dataset folder.")],
    checksums: Annotated[bool, typer.Option(help="Also verify every file's SHA-256.")] = False,
) -> None:
    """Validate a dataset folder; lists every problem with its file."""
    from i2s_flight.datasets import DatasetError, validate

    try:
        m = validate(path, checksums=checksums)
    except DatasetError as e:
        typer.echo(str(e), err=True)
        raise typer.Exit(1) from None
    typer.echo(
        f"{path}: {m.kind}, {m.episodes} episodes x {m.frames_per_episode} frames, {m.split}: ok"
    )


foresight_app = typer.Typer(
    help="Foresight (subgoal) models: serve one over Zenoh.", no_args_is_help=True
)
app.add_typer(foresight_app, name="foresight")


@foresight_app.command("serve")
def foresight_serve(
    model: Annotated[
        Path | None, typer.Option(help="Model folder (the backend's model_dir), e.g. for ip2p.")
    ] = None,
    backend: Annotated[
        str, typer.Option(help="Foresight backend by name: ip2p, final-image, ...")
    ] = "ip2p",
    option: Annotated[
        list[str] | None,
        typer.Option(
            "--option",
            "-o",
            help="Backend option k=v (YAML value), repeatable: -o steps=20 -o image=goal.png.",
        ),
    ] = None,
    listen: Annotated[
        list[str] | None,
        typer.Option(
            help="Zenoh endpoint to listen on, repeatable (default tcp/127.0.0.1:7450 unless --connect)."
        ),
    ] = None,
    connect: Annotated[
        list[str] | None,
        typer.Option(help="Zenoh endpoint (router or peer) to connect to, repeatable."),
    ] = None,
    key: Annotated[
        str, typer.Option(help="The queryable's key; one per served model.")
    ] = "i2s/foresight/imagine",
    tls_config: Annotated[
        Path | None,
        typer.Option(
            help="YAML/JSON of Zenoh TLS settings (root_ca_certificate, listen_certificate, ...)."
        ),
    ] = None,
    mode: Annotated[str, typer.Option(help="Zenoh mode: peer, client or router.")] = "peer",
    insecure: Annotated[
        bool,
        typer.Option("--insecure", help="Allow a plaintext --listen endpoint off loopback."),
    ] = False,
    queue_size: Annotated[
        int,
        typer.Option(help="Requests that may wait behind the one being served; more get 'busy'."),
    ] = 1,
) -> None:
    """Serve a foresight backend on a Zenoh queryable until Ctrl-C or SIGTERM; prints a
    READY line once serving. Vehicles use it with `foresight: {backend: remote}`."""
    import yaml

    from i2s_flight.foresight import FORESIGHTS, ForesightError, make_foresight
    from i2s_flight.foresight.remote import DEFAULT_FORESIGHT_ENDPOINT, zenoh_settings
    from i2s_flight.foresight.service import check_key, serve

    options: dict[str, object] = {}
    for item in option or []:
        name, sep, text = item.partition("=")
        if not sep or not name.strip():
            raise typer.BadParameter(f"--option: expected k=v, got {item!r}")
        try:
            options[name.strip()] = yaml.safe_load(text)
        except yaml.YAMLError as e:
            raise typer.BadParameter(f"--option {name}: cannot read {text!r}: {e}") from None
    if model is not None:
        if (
            not (model / "i2s_model.json").exists()
            and (model / "model" / "i2s_model.json").exists()
        ):
            typer.echo(
                f"foresight serve: --model {model} is a training run folder; its model is "
                f"--model {model / 'model'}",
                err=True,
            )
            raise typer.Exit(2)
        options["model_dir"] = str(model)
    if backend not in FORESIGHTS:  # backends in their own module register on import
        import contextlib
        import importlib

        with contextlib.suppress(ImportError):
            importlib.import_module(f"i2s_flight.foresight.{backend.replace('-', '_')}")
    try:
        check_key(key)
        settings = zenoh_settings(
            listen=listen or ([] if connect else [DEFAULT_FORESIGHT_ENDPOINT]),
            connect=connect or [],
            mode=mode,
            tls=tls_config,
            insecure=insecure,
        )
        fs = make_foresight(backend, **options)
    except (KeyError, ValueError, TypeError, ForesightError) as e:
        typer.echo(f"foresight serve: {e}", err=True)
        raise typer.Exit(2) from None
    raise typer.Exit(serve(settings, fs, key=key, queue_size=queue_size))


@app.command("train-foresight")
def train_foresight(
    data: Annotated[
        Path,
        typer.Option(
            help="Dataset folder (docs/datasets.md), e.g. from `i2s-flight dataset door`."
        ),
    ],
    out: Annotated[
        Path, typer.Option(help="Run folder: model/, checkpoints/, validation/, loss.jsonl.")
    ],
    init: Annotated[
        Path | None,
        typer.Option(help="Model folder to fine-tune (else a random model of --config)."),
    ] = None,
    config: Annotated[
        str | None,
        typer.Option(
            help="Architecture when training from scratch: tiny or small (default small)."
        ),
    ] = None,
    kind: Annotated[
        str,
        typer.Option(
            help="ip2p (InstructPix2Pix, an image-pair dataset), warp (the door's warp "
            "editor, a door-poses dataset) or reach-warp (the arm's, a reach-poses dataset; "
            "docs/foresight.md)."
        ),
    ] = "ip2p",
    views: Annotated[
        int, typer.Option(help="reach-warp: 2 (wrist and overhead, multi-view) or 1 (wrist).")
    ] = 2,
    pose_input: Annotated[
        bool,
        typer.Option(
            "--pose-input",
            help="reach-warp: the model also reads the arm's own wrist-camera pose (kinematics).",
        ),
    ] = False,
    val: Annotated[
        Path | None,
        typer.Option(
            help="warp, reach-warp: a held-out door-poses / reach-poses folder to measure on."
        ),
    ] = None,
    threads: Annotated[int, typer.Option(help="warp: torch CPU threads.")] = 2,
    steps: Annotated[
        int | None,
        typer.Option(help="Optimiser steps (ip2p default 30000 as the paper; warp 4000)."),
    ] = None,
    lr: Annotated[
        float | None,
        typer.Option(help="Learning rate (ip2p default 5e-5 as the paper; warp 2e-3)."),
    ] = None,
    warmup_steps: Annotated[int, typer.Option(help="Linear warm-up steps (paper: 500).")] = 500,
    lr_schedule: Annotated[
        str, typer.Option(help="After warm-up: constant or cosine.")
    ] = "constant",
    batch_size: Annotated[
        int | None,
        typer.Option(help="Pairs per micro-batch (ip2p default 4 as the paper; warp 64)."),
    ] = None,
    grad_accum: Annotated[
        int, typer.Option(help="Micro-batches per optimiser step (paper: 4).")
    ] = 4,
    size: Annotated[
        int, typer.Option(help="Training image width = height, px (paper: 256).")
    ] = 256,
    conditioning_dropout: Annotated[
        float, typer.Option(help="q: 2q of the pairs lose the prompt, q the images (paper: 0.05).")
    ] = 0.05,
    vae_steps: Annotated[
        int | None,
        typer.Option(help="Autoencoder steps first (default 2000 from scratch, 0 with --init)."),
    ] = None,
    aux_view: Annotated[
        list[str] | None,
        typer.Option(
            help="Auxiliary view of the dataset to condition on, repeatable (default: all)."
        ),
    ] = None,
    mixed_precision: Annotated[
        str, typer.Option(help="auto, no, fp16 or bf16 (CUDA only).")
    ] = "auto",
    device: Annotated[str, typer.Option(help="auto, cpu, cuda, cuda:1, ...")] = "auto",
    seed: Annotated[int, typer.Option(help="Seeds the model, the data order and every draw.")] = 0,
    checkpoint_every: Annotated[
        int, typer.Option(help="Checkpoint every N steps (0: only at the end).")
    ] = 1000,
    validate_every: Annotated[
        int, typer.Option(help="Validation subgoal grid every N steps (0: never).")
    ] = 1000,
    max_minutes: Annotated[
        float | None,
        typer.Option(help="Stop after this many minutes (checkpoint and model saved)."),
    ] = None,
    resume: Annotated[
        bool, typer.Option("--resume", help="Go on from the latest checkpoint in --out.")
    ] = False,
    no_progress: Annotated[bool, typer.Option("--no-progress", help="No progress bar.")] = False,
) -> None:
    """Train a foresight model (docs/foresight.md): InstructPix2Pix (--kind ip2p) or the
    warp editor (--kind warp); the final model is OUT/model."""
    if kind in ("warp", "reach-warp"):
        _train_warp(
            kind, data, out, val, steps, lr, batch_size, threads, seed, max_minutes, views,
            pose_input,
        )  # fmt: skip
        return
    if kind != "ip2p":
        raise typer.BadParameter(f"--kind: expected ip2p, warp or reach-warp, got {kind!r}")
    steps = 30_000 if steps is None else steps
    lr = 5e-5 if lr is None else lr
    batch_size = 4 if batch_size is None else batch_size
    if init is not None and config is not None:
        raise typer.BadParameter(
            "--init and --config exclude each other (--init's model has its own)"
        )
    from i2s_flight.datasets import DatasetError
    from i2s_flight.foresight.models import ModelFolderError
    from i2s_flight.foresight.train import TrainConfig, TrainError
    from i2s_flight.foresight.train import train_foresight as run_training

    try:
        cfg = TrainConfig(
            data=data, out=out, init=init, config=config or "small", steps=steps, lr=lr,
            warmup_steps=warmup_steps, lr_schedule=lr_schedule, batch_size=batch_size,
            grad_accum=grad_accum, image_size=size, conditioning_dropout=conditioning_dropout,
            vae_steps=vae_steps, aux_views=tuple(aux_view) if aux_view else None,
            mixed_precision=mixed_precision, device=device, seed=seed,
            checkpoint_every=checkpoint_every, validate_every=validate_every,
            max_minutes=max_minutes, resume=resume, progress=not no_progress,
        )  # fmt: skip
        report = run_training(cfg)
    except (TrainError, DatasetError, ModelFolderError) as e:
        typer.echo(f"train-foresight: {e}", err=True)
        raise typer.Exit(2) from None
    losses = report.losses()
    last = f", last loss {losses[-1]:.4f}" if losses else ""
    typer.echo(
        f"{out}: {report.step} steps ({report.vae_step} VAE steps), {report.stopped}, "
        f"{report.seconds:.0f} s on {report.device} (mixed precision: {report.precision}){last}; "
        f"model: {report.model_dir}"
    )


def _train_warp(
    kind: str,
    data: Path,
    out: Path,
    val: Path | None,
    steps: int | None,
    lr: float | None,
    batch_size: int | None,
    threads: int,
    seed: int,
    max_minutes: float | None,
    views: int,
    pose_input: bool = False,
) -> None:
    from i2s_flight.foresight.warp_train import WarpTrainConfig, train_warp

    defaults = WarpTrainConfig()
    common: dict[str, Any] = {
        "steps": steps or defaults.steps,
        "lr": lr or defaults.lr,
        "batch_size": batch_size or defaults.batch_size,
        "threads": threads,
        "seed": seed,
        "max_minutes": max_minutes,
    }
    try:
        if kind == "warp":
            report = train_warp(data, out, WarpTrainConfig(**common), val=val, progress=typer.echo)
        else:
            from i2s_flight.foresight.reach_warp_train import (
                ReachWarpTrainConfig,
                train_reach_warp,
            )

            if views not in (1, 2):
                raise typer.BadParameter(f"--views: 1 or 2, got {views}")
            cfg = ReachWarpTrainConfig(**common, views=views, pose_input=pose_input)
            report = train_reach_warp(data, out, cfg, val=val, progress=typer.echo)
    except ValueError as e:
        typer.echo(f"train-foresight: {e}", err=True)
        raise typer.Exit(2) from None
    quality = report.get("val", {}).get("warp_model")
    measured = (
        f"; held-out subgoals at {quality['of_copy']:.2f} of copying's photometric error"
        if quality
        else ""
    )
    typer.echo(
        f"{out}: {report['steps']} steps ({report['stopped']}), {report['wall_s']:.0f} s on the "
        f"CPU with {threads} torch thread(s){measured}; model: {out / 'model'}"
    )


@app.command("train-policy")
def train_policy(
    data: Annotated[Path, typer.Option(help="Dataset folder with camera poses (door).")],
    out: Annotated[Path, typer.Option(help="Run folder: model/, loss.jsonl, train_config.json.")],
    steps: Annotated[int, typer.Option(help="Optimiser steps.")] = 20_000,
    max_minutes: Annotated[
        float | None, typer.Option(help="Stop after this many minutes (model saved).")
    ] = None,
    seed: Annotated[int, typer.Option(help="Seeds the model, the data order and every draw.")] = 0,
    size: Annotated[int, typer.Option(help="Training image width = height, px.")] = 64,
    batch_size: Annotated[int, typer.Option(help="Frames per step.")] = 64,
    lr: Annotated[float, typer.Option(help="Peak learning rate (cosine decay).")] = 3e-4,
    model: Annotated[str, typer.Option(help="Model size: tiny or small.")] = "small",
    horizon: Annotated[int, typer.Option(help="Actions predicted per frame.")] = 1,
    action_space: Annotated[
        str, typer.Option(help="camera4 (x, y, z, yaw: a multirotor) or camera6.")
    ] = "camera4",
    val: Annotated[
        Path | None, typer.Option(help="Dataset to report sampled-action errors on.")
    ] = None,
    val_every: Annotated[int, typer.Option(help="Validate every N steps.")] = 1000,
) -> None:
    """Train the Pose-Diffusion baseline (docs/foresight.md); the model is OUT/model."""
    from i2s_flight.datasets import DatasetError
    from i2s_flight.policy.train import PolicyTrainConfig, TrainError
    from i2s_flight.policy.train import train_policy as run_training

    try:
        cfg = PolicyTrainConfig(
            data=data, out=out, steps=steps, max_minutes=max_minutes, seed=seed, size=size,
            batch_size=batch_size, lr=lr, model=model, horizon=horizon,
            action_space=action_space, val_data=val, val_every=val_every,
        )  # fmt: skip
        report = run_training(cfg)
    except (TrainError, DatasetError) as e:
        typer.echo(f"train-policy: {e}", err=True)
        raise typer.Exit(2) from None
    last = f", last loss {report.losses[-1]:.4f}" if report.losses else ""
    typer.echo(f"{out}: {report.steps} steps, {report.stopped}, {report.seconds:.0f} s{last}")


agent_app = typer.Typer(
    help="Robot agents: run an arm (simulated or real) on Zenoh for the core to drive.",
    no_args_is_help=True,
)
app.add_typer(agent_app, name="agent")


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
app.add_typer(keys_app, name="keys")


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
app.add_typer(certs_app, name="certs")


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


def _camera_args(size: str, rate_hz: float, pitch_up_deg: float) -> dict[str, float]:
    try:
        w, h = (int(x) for x in size.lower().split("x"))
    except ValueError:
        raise typer.BadParameter(
            f"--camera-size: expected WxH such as 256x256, got {size!r}"
        ) from None
    return {"width": w, "height": h, "rate_hz": rate_hz, "pitch_up_deg": pitch_up_deg}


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
