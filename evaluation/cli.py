"""``i2s-flight eval ...``: the evaluation commands (heavy imports stay inside them)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

eval_app = typer.Typer(
    help="Evaluate methods on held-out scenes and write a results folder.", no_args_is_help=True
)

# The options every eval command takes, said once.
Seeds = Annotated[str, typer.Option(help="World seeds: A-B (inclusive), A,B,C or a mix.")]
Out = Annotated[Path, typer.Option(help="Results folder (new, or one to resume).")]
AllowTrainingSeeds = Annotated[
    bool,
    typer.Option("--allow-training-seeds", help="Accept seeds below 1,000,000 (training scenes)."),
]
MethodOption = Annotated[
    list[str] | None,
    typer.Option(help="KIND.KEY=VALUE for every method of a kind, e.g. ip2p.steps=20."),
]
Reuse = Annotated[
    list[Path] | None,
    typer.Option(help="Take finished episodes (same missions, size, method) from this folder."),
]
NoPlots = Annotated[bool, typer.Option("--no-plots", help="Skip the plots.")]


@eval_app.command("door")
def eval_door(
    seeds: Seeds,
    methods: Annotated[
        str,
        typer.Option(
            help="Comma-separated: oracle, rtvs-final, cam-axis, ip2p:DIR, warp:DIR, pose-diffusion:DIR."
        ),
    ],
    out: Out,
    jobs: Annotated[int, typer.Option(help="Episodes flown in parallel.")] = 1,
    mission: Annotated[
        Path | None,
        typer.Option(help="Base mission (default: the shipped door_cross.yaml)."),
    ] = None,
    size: Annotated[
        int | None, typer.Option(help="Camera width = height override, px (shipped: 256).")
    ] = None,
    plot_seed: Annotated[
        int | None, typer.Option(help="The scene of the per-step plots (default: the first).")
    ] = None,
    episode_timeout_s: Annotated[
        float, typer.Option(help="Wall-time limit of one episode, s.")
    ] = 1200.0,
    allow_training_seeds: AllowTrainingSeeds = False,
    method_option: MethodOption = None,
    reuse: Reuse = None,
    no_plots: NoPlots = False,
    wall_clock: Annotated[
        bool,
        typer.Option(
            "--wall-clock",
            help="Fly in plain lockstep with the app on the wall clock (the setting before "
            "deterministic flights; results then vary with the machine's load).",
        ),
    ] = False,
    world: Annotated[
        str,
        typer.Option(
            help="Scene: door (paper difficulty, a start pose drawn per seed) or door-easy "
            "(the door straight ahead: the earlier table)."
        ),
    ] = "door",
    executor: Annotated[
        str,
        typer.Option(
            help="Where episodes run: local (--jobs processes here) or ray (Ray tasks; the "
            "ray extra)."
        ),
    ] = "local",
    address: Annotated[
        str | None,
        typer.Option(
            help="--executor ray: the cluster to join (auto, ray://HEAD:10001); default: a "
            "local Ray instance of --jobs CPUs."
        ),
    ] = None,
) -> None:
    """Fly every method on the same door scenes (each episode in its own process with its
    own embedded SITL, in deterministic lockstep: a rerun flies the same flights) and write
    table.md, results.json and plots/ to --out. Rerun the same command to resume: finished
    episodes are kept."""
    from evaluation.door import SHIPPED_DOOR_MISSION, EvalConfig, run_eval
    from evaluation.report import write_results

    seed_list, method_list = _seeds_and_methods(
        seeds, methods, method_option, allow_training_seeds, size, "training rooms"
    )
    base = mission or SHIPPED_DOOR_MISSION
    if world not in ("door", "door-easy"):
        raise typer.BadParameter(f"--world: expected door or door-easy, got {world!r}")
    if not base.is_file():
        raise typer.BadParameter(f"--mission: no such file {str(base)!r}")
    cfg = EvalConfig(
        seeds=seed_list,
        methods=method_list,
        out=out,
        mission=base,
        size=size,
        jobs=jobs,
        episode_timeout_s=episode_timeout_s,
        reuse=list(reuse or []),
        deterministic=not wall_clock,
        world=world,
        executor=executor,
        address=address,
        plot_seed=plot_seed,
    )
    try:
        records = run_eval(cfg, progress=typer.echo)
    except (ValueError, RuntimeError) as e:
        typer.secho(str(e), fg="red", err=True)
        raise typer.Exit(2) from None
    specs = {m.key: m.spec for m in method_list}
    write_results(out, records, specs, seed_list, plot_seed=plot_seed, plots=not no_plots)
    typer.echo((out / "table.md").read_text(encoding="utf-8"))
    typer.echo(f"results: {out / 'table.md'}, {out / 'results.json'}, {out / 'plots'}")


def _seeds_and_methods(
    seeds: str,
    methods: str,
    method_option: list[str] | None,
    allow_training_seeds: bool,
    size: int | None,
    trained_on: str,
) -> tuple[list[int], list[Any]]:
    """The options door and reach share, checked the same way."""
    from evaluation.methods import apply_method_options, parse_methods
    from evaluation.seeds import parse_seeds, training_seeds

    try:
        seed_list = parse_seeds(seeds)
        method_list = apply_method_options(parse_methods(methods), method_option or [])
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None
    low = training_seeds(seed_list)
    if low and not allow_training_seeds:
        raise typer.BadParameter(
            f"--seeds: {len(low)} seed(s) below 1000000 (e.g. {low[0]}) are {trained_on}; "
            "evaluate on held-out seeds >= 1000000 or pass --allow-training-seeds"
        )
    if size is not None and not 32 <= size <= 1024:
        raise typer.BadParameter(f"--size: must be in [32, 1024], got {size}")
    return seed_list, method_list


@eval_app.command("reach")
def eval_reach(
    seeds: Seeds,
    methods: Annotated[
        str,
        typer.Option(
            help="Comma-separated: oracle, rtvs-final, cam-axis, ip2p:DIR, reach-warp:DIR."
        ),
    ],
    out: Out,
    tasks: Annotated[
        str, typer.Option(help="all, or comma-separated: red_cube, charger, window, ...")
    ] = "all",
    jobs: Annotated[int, typer.Option(help="Episodes run in parallel.")] = 1,
    size: Annotated[
        int | None, typer.Option(help="Wrist camera width = height override, px (shipped: 96).")
    ] = None,
    agent_ports: Annotated[
        str | None,
        typer.Option(
            help="TCP ports FIRST-LAST for the episodes' arm agents, split between the jobs "
            "(default: $I2S_AGENT_PORTS, else 17400-17599)."
        ),
    ] = None,
    episode_timeout_s: Annotated[
        float, typer.Option(help="Wall-time limit of one episode, s.")
    ] = 300.0,
    allow_training_seeds: AllowTrainingSeeds = False,
    method_option: MethodOption = None,
    reuse: Reuse = None,
    no_plots: NoPlots = False,
) -> None:
    """Run every method on the same held-out scenes of each reach task (each episode an
    i2s-flight mission process with its own simulated arm agent) and write table.md,
    results.json and plots/ to --out. Rerun the same command to resume."""
    import os

    from evaluation.ports import DEFAULT_AGENT_PORTS
    from evaluation.reach import ReachEvalConfig, parse_tasks, run_reach_eval
    from evaluation.reach_episodes import AGENT_PORTS_ENV
    from evaluation.reach_report import write_reach_results

    seed_list, method_list = _seeds_and_methods(
        seeds, methods, method_option, allow_training_seeds, size, "training scenes"
    )
    try:
        task_list = parse_tasks(tasks)
    except ValueError as e:
        raise typer.BadParameter(str(e)) from None
    ports = agent_ports or os.environ.get(AGENT_PORTS_ENV, "").strip() or DEFAULT_AGENT_PORTS
    cfg = ReachEvalConfig(
        seeds=seed_list,
        methods=method_list,
        tasks=task_list,
        out=out,
        size=size,
        jobs=jobs,
        episode_timeout_s=episode_timeout_s,
        agent_ports=ports,
        reuse=list(reuse or []),
    )
    try:
        records = run_reach_eval(cfg, progress=typer.echo)
    except ValueError as e:
        typer.secho(str(e), fg="red", err=True)
        raise typer.Exit(2) from None
    specs = {m.key: m.spec for m in method_list}
    write_reach_results(out, records, specs, seed_list, task_list, plots=not no_plots)
    typer.echo((out / "table.md").read_text(encoding="utf-8"))
    typer.echo(f"results: {out / 'table.md'}, {out / 'results.json'}, {out / 'plots'}")


@eval_app.command("doc")
def eval_doc(
    folders: Annotated[list[Path], typer.Argument(help="Results folders of i2s-flight eval.")],
    to: Annotated[Path, typer.Option(help="The page to write.")] = Path("docs/results.md"),
    notes: Annotated[
        Path | None, typer.Option(help="A Markdown file whose text goes under the title.")
    ] = None,
    keep: Annotated[
        list[str] | None,
        typer.Option(help="Carry the page's section of this name over as it is (repeatable)."),
    ] = None,
) -> None:
    """Write docs/results.md (tables, commands, plots) from results folders."""
    from evaluation.results_doc import write_results_doc

    try:
        text = notes.read_text(encoding="utf-8") if notes else ""
        page = write_results_doc(folders, to, text, keep=list(keep or []))
    except (ValueError, OSError) as e:
        typer.secho(str(e), fg="red", err=True)
        raise typer.Exit(2) from None
    typer.echo(f"wrote {page}")
