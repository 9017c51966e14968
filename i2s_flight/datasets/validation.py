"""Checking a dataset folder against every rule of the format (:func:`validate`), and
one episode folder (the writer checks one it finds before it resumes)."""

from __future__ import annotations

import csv
import json
from pathlib import Path

from i2s_flight.datasets.images import _sha256, png_size
from i2s_flight.datasets.manifest import (
    EPISODE_JSON,
    EPISODES,
    MANIFEST,
    PARTIAL_PREFIX,
    SAMPLES_CSV,
    DatasetError,
    Manifest,
    episode_dir_name,
    expected_rows,
    image_name,
    read_manifest,
    sample_columns,
)

# ---------------------------------------------------------------------------- validation


def _parse_episode_name(name: str) -> int | None:
    return int(name) if len(name) == 6 and name.isdigit() else None


def _check_episode(
    d: Path, index: int, m: Manifest, prompts: dict[int, str] | None, *, checksums: bool
) -> list[str]:
    """Problems of one episode folder (empty if fine); fills ``prompts[index]``."""
    path = d / EPISODE_JSON
    try:
        rec = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        return [f"{path}: missing"]
    except (OSError, ValueError) as e:
        return [f"{path}: unreadable ({e})"]
    if not isinstance(rec, dict):
        return [f"{path}: expected a JSON object"]
    problems = []
    expect = {
        "fingerprint": m.fingerprint,
        "episode": index,
        "seed": m.seed_of(index),
        "frames": m.frames_per_episode,
        "views": list(m.views),
    }
    for key, value in expect.items():
        if rec.get(key) != value:
            why = " (made with other arguments or code)" if key == "fingerprint" else ""
            problems.append(f"{path}: {key} is {rec.get(key)!r}, expected {value!r}{why}")
    if rec.get("prompt") not in m.prompts:
        problems.append(f"{path}: prompt {rec.get('prompt')!r} not in the manifest's {m.prompts}")
    elif prompts is not None:
        prompts[index] = rec["prompt"]
    if problems:
        return problems
    files = rec.get("files") or {}
    wanted = {image_name(v, k) for v in m.views for k in range(m.frames_per_episode)}
    on_disk = {p.name for p in d.iterdir()} - {EPISODE_JSON}
    for name in sorted(on_disk - wanted):
        problems.append(f"{d / name}: unexpected file (not one of this dataset's frames)")
    for name in sorted(wanted):
        f = d / name
        meta = files.get(name)
        if meta is None:
            problems.append(f"{path}: no record of {name}")
            continue
        if name not in on_disk:
            problems.append(f"{f}: missing")
            continue
        size = f.stat().st_size
        if size != meta.get("bytes"):
            problems.append(f"{f}: {size} bytes, episode.json says {meta.get('bytes')} (corrupt?)")
            continue
        try:
            wh = png_size(f)
        except ValueError as e:
            problems.append(str(e))
            continue
        if wh != (m.width, m.height):
            problems.append(f"{f}: {wh[0]}x{wh[1]}, expected {m.width}x{m.height}")
        elif checksums and _sha256(f) != meta.get("sha256"):
            problems.append(f"{f}: SHA-256 differs from episode.json (corrupt)")
    return problems


def validate(
    root: Path | str, *, checksums: bool = False, allow_incomplete: bool = False
) -> Manifest:
    """Check a dataset folder and return its manifest; DatasetError lists every problem
    with the file it is in: a missing or edited manifest, an unfinished run, episodes
    missing, extra or from another run (fingerprint), wrong frame counts or image sizes,
    missing or truncated files, a samples.csv that does not match. ``checksums``: also
    compare every file's SHA-256 with its episode.json (reads every byte)."""
    root = Path(root)
    m = read_manifest(root)
    problems: list[str] = []
    if not m.complete and not allow_incomplete:
        problems.append(
            f"{root / MANIFEST}: complete is false: the generator did not finish; run the "
            "same command again to resume"
        )
    episodes_dir = root / EPISODES
    prompts: dict[int, str] = {}
    present: set[int] = set()
    if not episodes_dir.is_dir():
        problems.append(f"{episodes_dir}: missing")
    else:
        for p in sorted(episodes_dir.iterdir()):
            if p.name.startswith(PARTIAL_PREFIX):
                problems.append(f"{p}: partial episode left by an interrupted run")
                continue
            index = _parse_episode_name(p.name)
            if index is None or index >= m.episodes or not p.is_dir():
                problems.append(f"{p}: not an episode of this dataset ({m.episodes} episodes)")
                continue
            present.add(index)
            problems += _check_episode(p, index, m, prompts, checksums=checksums)
        missing = sorted(set(range(m.episodes)) - present)
        if missing and m.complete:
            shown = ", ".join(str(episodes_dir / episode_dir_name(e)) for e in missing[:5])
            problems.append(f"{len(missing)} episode folder(s) missing: {shown}")
    if m.complete and not problems:
        problems += _check_samples(root, m, prompts)
    if problems:
        raise DatasetError(root, problems)
    return m


def _check_samples(root: Path, m: Manifest, prompts: dict[int, str]) -> list[str]:
    path = root / SAMPLES_CSV
    try:
        with open(path, newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            header = list(reader.fieldnames or [])
            rows = list(reader)
    except FileNotFoundError:
        return [f"{path}: missing"]
    if header != sample_columns(m.views):
        return [f"{path}: header {header}, expected {sample_columns(m.views)}"]
    want = expected_rows(m, prompts)
    if len(rows) != len(want):
        return [
            f"{path}: {len(rows)} rows, expected {len(want)} ({m.episodes} x {m.pairs_per_episode})"
        ]
    for i, (got, exp) in enumerate(zip(rows, want, strict=True)):
        if got != exp:
            return [f"{path}: row {i + 2} is {got}, expected {exp}"]
    return []
