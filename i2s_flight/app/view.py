"""``i2s-flight view RUN_DIR``: a flight's Rerun recording, opened in the web viewer.

``RUN_DIR`` is a run folder (``runs/<timestamp>_<mission>/``) or an evaluation folder
(``i2s-flight eval ... --out DIR``), where ``--episode METHOD/SEED`` (door) or
``METHOD/TASK/SEED`` (reach) picks the episode; without it the episodes are listed.

A run's ``flight.rrd`` (written while it flew, camera frames included) is served as it
is; a run without one, or ``--rebuild``, gets it built from ``flight.jsonl`` and the
images by the same converter (:func:`~i2s_flight.app.recording.record_run`; no camera
frames then, as a run folder keeps none). The viewer serves on loopback only, as the live
view does; ``--no-serve`` only writes the file.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from i2s_flight.app.recording import RECORDING_NAME

EXIT_INVALID = 2


def episode_runs(folder: Path) -> dict[str, Path]:
    """An evaluation folder's episodes, ``METHOD/SEED`` (or ``METHOD/TASK/SEED``) to the
    run folder each flew in (records under ``episodes/``; those whose run is gone are left
    out)."""
    found: dict[str, Path] = {}
    root = folder / "episodes"
    for rec_path in sorted(root.rglob("*.json")) if root.is_dir() else []:
        try:
            run_dir = json.loads(rec_path.read_text(encoding="utf-8")).get("run_dir") or ""
        except (OSError, ValueError, AttributeError):
            continue
        run = Path(run_dir)
        if run_dir and (run / "flight.jsonl").is_file():
            found[rec_path.relative_to(root).with_suffix("").as_posix()] = run
    return found


def resolve_run(path: Path, episode: str | None) -> Path:
    """The run folder to view; ValueError (one line) naming what is wrong."""
    if (path / "flight.jsonl").is_file():
        if episode is not None:
            raise ValueError(f"--episode: {path} is a run folder, not an evaluation folder")
        return path
    if not path.is_dir():
        raise ValueError(f"{path}: no such folder")
    runs = episode_runs(path)
    if not runs:
        raise ValueError(f"{path}: neither a run folder (no flight.jsonl) nor an evaluation folder")
    if episode is None:
        raise ValueError(
            f"{path} is an evaluation folder: pick an episode with --episode, one of "
            + ", ".join(runs)
        )
    if episode not in runs:
        raise ValueError(f"--episode {episode!r}: not in {path}; it has {', '.join(runs)}")
    return runs[episode]


def build_recording(run: Path, *, rebuild: bool = False) -> tuple[Path, dict[str, int] | None]:
    """``run/flight.rrd``: the one recorded in flight, or built from the log (``rebuild``,
    or none there). Returns its path and, when built, what went into it."""
    from i2s_flight.app.recording import file_sink, record_run

    rrd = run / RECORDING_NAME
    if rrd.is_file() and not rebuild:
        return rrd, None
    tmp = rrd.with_suffix(".rrd.tmp")
    counts = record_run(run, [file_sink(tmp)])
    tmp.replace(rrd)
    return rrd, counts


def serve_file(rrd: Path, host: str, web_port: int, grpc_port: int) -> str:
    """Serve ``rrd`` in Rerun's web viewer on loopback; returns the URL to open."""
    import rerun as rr

    from i2s_flight.app.recorder import LiveView
    from i2s_flight.app.recording import APPLICATION_ID, blueprint

    view = LiveView(host, web_port, grpc_port)
    stream = rr.RecordingStream(APPLICATION_ID)
    stream.set_sinks(view.sink(), default_blueprint=blueprint())
    # The file's chunks as they are (a killed flight's file too: the reader stops at its
    # last complete message).
    stream.send_chunks(rr.chunk.RrdReader(rrd).stream().to_chunks())
    stream.flush(timeout_sec=30.0)
    _STREAMS.append(stream)  # the relay lives as long as its stream
    return view.start_web()


_STREAMS: list[Any] = []


def view(
    path: Annotated[Path, typer.Argument(help="A run folder, or an evaluation folder.")],
    episode: Annotated[
        str | None,
        typer.Option(
            help="In an evaluation folder: METHOD/SEED (door) or METHOD/TASK/SEED (reach)."
        ),
    ] = None,
    rebuild: Annotated[
        bool,
        typer.Option("--rebuild", help="Build flight.rrd from flight.jsonl even if one is there."),
    ] = False,
    no_serve: Annotated[
        bool, typer.Option("--no-serve", help="Only write flight.rrd; print its path.")
    ] = False,
    host: Annotated[
        str, typer.Option(help="Where the viewer listens (loopback only).")
    ] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="The web viewer's port.")] = 9090,
    grpc_port: Annotated[
        int, typer.Option(help="The port the viewer reads the data from (0: any free one).")
    ] = 0,
) -> None:
    """Open a flight's recording (camera, subgoals, trajectory and signals on one timeline)
    in Rerun's web viewer, served from this machine; Ctrl-C stops it."""
    from i2s_flight.app.console import stderr_console
    from i2s_flight.app.recorder import check_view_host

    console = stderr_console()
    try:
        run = resolve_run(path, episode)
        if not no_serve:
            host = check_view_host(host)
        rrd, counts = build_recording(run, rebuild=rebuild)
    except (ValueError, OSError) as e:
        console.print(f"view: {e}", style="red", markup=False, soft_wrap=True)
        raise typer.Exit(EXIT_INVALID) from None
    what = "built from the log" if counts is not None else "recorded in flight"
    print(f"recording: {rrd} ({what})", flush=True)
    if no_serve:
        return
    url = serve_file(rrd, host, port, grpc_port)
    print(f"open: {url}", flush=True)
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
