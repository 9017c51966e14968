"""``i2s-flight dataset ...``: render and check the training sets."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

dataset_app = typer.Typer(
    help="Render foresight datasets and check dataset folders.", no_args_is_help=True
)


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
    jitter_deg: Annotated[
        float | None,
        typer.Option(help="Heading spread about the expert path, deg either side (default 24)."),
    ] = None,
    jobs: Annotated[int, typer.Option(help="Worker processes.")] = 1,
) -> None:
    """Views at poses around the expert paths with the warp editor's targets
    (docs/foresight.md); rerun to resume."""
    from sitl.dataset_door_poses import DoorPosesConfig, generate_door_poses

    try:
        spread = {} if jitter_deg is None else {"jitter_deg": jitter_deg}
        config = DoorPosesConfig(seeds=seeds, seed_start=seed, samples=samples, size=size, **spread)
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


def register(app: typer.Typer) -> None:
    """Add these commands to the ``i2s-flight`` app, in help order."""
    app.add_typer(dataset_app, name="dataset")
