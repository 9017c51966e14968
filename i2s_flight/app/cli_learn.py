"""``i2s-flight foresight serve``, ``train-foresight``, ``train-policy``: the learned parts."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

foresight_app = typer.Typer(
    help="Foresight (subgoal) models: serve one over Zenoh.", no_args_is_help=True
)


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
    if report.process != 0:
        return  # under `accelerate launch`, the main process reports
    losses = report.losses()
    last = f", last loss {losses[-1]:.4f}" if losses else ""
    procs = f" x {report.processes} processes" if report.processes > 1 else ""
    typer.echo(
        f"{out}: {report.step} steps ({report.vae_step} VAE steps), {report.stopped}, "
        f"{report.seconds:.0f} s on {report.device}{procs} (mixed precision: {report.precision}){last}; "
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


def register(app: typer.Typer) -> None:
    """Add these commands to the ``i2s-flight`` app, in help order."""
    app.add_typer(foresight_app, name="foresight")
    app.command("train-foresight")(train_foresight)
    app.command("train-policy")(train_policy)
