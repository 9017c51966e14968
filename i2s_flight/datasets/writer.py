"""Writing a dataset: one episode at a time, atomically (a partial folder renamed
when complete), then ``samples.csv`` and ``complete: true`` (:class:`DatasetWriter`)."""

from __future__ import annotations

import contextlib
import csv
import fcntl
import hashlib
import json
import os
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import replace
from pathlib import Path
from typing import IO, Any

import numpy as np

from i2s_flight.datasets.images import encode_png
from i2s_flight.datasets.manifest import (
    EPISODE_JSON,
    EPISODES,
    EVAL_SEED_START,
    FORMAT_NAME,
    FORMAT_VERSION,
    LOCK,
    MANIFEST,
    PARTIAL_PREFIX,
    SAMPLES_CSV,
    DatasetError,
    Manifest,
    _dumps,
    _write_atomic,
    episode_dir_name,
    expected_rows,
    image_name,
    read_manifest,
    sample_columns,
)
from i2s_flight.datasets.validation import _check_episode, _parse_episode_name

# ---------------------------------------------------------------------------- writing


def write_episode(
    root: Path | str,
    manifest: Manifest,
    episode: int,
    images: Mapping[str, Sequence[np.ndarray]],
    *,
    prompt: str | None = None,
    info: Mapping[str, Any] | None = None,
) -> Path:
    """Write one episode atomically: PNGs and episode.json into a ``.partial-`` folder,
    then rename it to ``episodes/<index>``. ``images[view]``: ``frames_per_episode``
    HxWx3 uint8 arrays for every view of the manifest. ``info``: generator-specific JSON
    (poses, world description). Safe to call from worker processes (one per episode)."""
    root = Path(root)
    # 1. Check what we were given against the manifest.
    if not 0 <= episode < manifest.episodes:
        raise ValueError(f"write_episode: episode {episode} outside 0..{manifest.episodes - 1}")
    prompt = manifest.prompts[0] if prompt is None else prompt
    if prompt not in manifest.prompts:
        raise ValueError(f"write_episode: prompt {prompt!r} not in manifest {manifest.prompts}")
    if set(images) != set(manifest.views):
        raise ValueError(
            f"write_episode: views {sorted(images)} given, manifest has {list(manifest.views)}"
        )
    n, shape = manifest.frames_per_episode, (manifest.height, manifest.width, 3)
    for view in manifest.views:
        frames = images[view]
        if len(frames) != n:
            raise ValueError(f"write_episode: view {view!r} has {len(frames)} frames, expected {n}")
        for k, img in enumerate(frames):
            if np.shape(img) != shape or np.asarray(img).dtype != np.uint8:
                raise ValueError(
                    f"write_episode: {view} frame {k} is {np.shape(img)} "
                    f"{np.asarray(img).dtype}, expected {shape} uint8"
                )
    # 2. Write into a partial folder.
    episodes_dir = root / EPISODES
    final = episodes_dir / episode_dir_name(episode)
    tmp = episodes_dir / f"{PARTIAL_PREFIX}{episode_dir_name(episode)}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    files: dict[str, dict[str, Any]] = {}
    for view in manifest.views:
        for k, img in enumerate(images[view]):
            blob = encode_png(np.asarray(img))
            name = image_name(view, k)
            (tmp / name).write_bytes(blob)
            files[name] = {"bytes": len(blob), "sha256": hashlib.sha256(blob).hexdigest()}
    record = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "fingerprint": manifest.fingerprint,
        "episode": int(episode),
        "seed": manifest.seed_of(episode),
        "prompt": prompt,
        "frames": n,
        "views": list(manifest.views),
        "files": files,
        "info": dict(info or {}),
    }
    (tmp / EPISODE_JSON).write_text(_dumps(record), encoding="utf-8")
    # 3. Publish.
    if final.exists():
        shutil.rmtree(tmp)
        raise FileExistsError(f"write_episode: {final} appeared meanwhile (two writers?)")
    os.rename(tmp, final)
    return final


class DatasetWriter:
    """Creates or resumes a dataset folder for one generator run.

    Opening takes an exclusive lock (``DIR/.lock``), writes the manifest with
    ``complete: false`` (or checks that the existing one asks for the same thing) and
    removes ``.partial-`` folders left by an interrupted run. :meth:`done` says which
    episodes exist (checking each one's episode.json and files, and clearing
    ``complete`` if some are missing); :meth:`finish` writes samples.csv and marks the
    manifest complete. Call :meth:`done` before writing episodes.
    """

    def __init__(self, root: Path | str, manifest: Manifest) -> None:
        self.root = Path(root)
        self.manifest = replace(manifest, complete=False)
        if self.manifest.split == "mixed":
            raise ValueError(
                f"seeds {self.manifest.seeds.start}..{self.manifest.seeds.stop - 1} straddle "
                f"EVAL_SEED_START={EVAL_SEED_START}: training seeds stay below it, evaluation "
                "seeds start at it"
            )
        self._lock: IO[str] | None = None
        self._open()

    def _open(self) -> None:
        root = self.root
        # 1. The folder: new, empty, or an existing dataset; anything else is refused.
        if root.exists() and not root.is_dir():
            raise DatasetError(root, [f"{root}: exists and is not a folder"])
        root.mkdir(parents=True, exist_ok=True)
        self._lock = open(root / LOCK, "a+")  # noqa: SIM115 (held until close())
        try:
            fcntl.flock(self._lock.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            self._lock = None
            raise DatasetError(
                root, [f"{root / LOCK}: another generator is writing this folder"]
            ) from None
        try:
            manifest_path = root / MANIFEST
            if manifest_path.exists():
                # 2a. Resume: the manifest must ask for exactly what this run asks for.
                existing = read_manifest(root)
                diff = existing.differences(self.manifest)
                if diff:
                    raise DatasetError(
                        root,
                        [
                            f"{manifest_path}: this folder was made with other arguments; "
                            "use the same ones to resume, or a new --out folder"
                        ]
                        + [f"{manifest_path}: {d}" for d in diff],
                    )
                self.manifest = existing  # done() clears `complete` if episodes are missing
            else:
                # 2b. New: only an empty folder (or one holding just our lock) is taken.
                others = sorted(p.name for p in root.iterdir() if p.name != LOCK)
                if others:
                    raise DatasetError(
                        root,
                        [
                            f"{root}: not empty and has no {MANIFEST} (holds {', '.join(others[:5])}"
                            f"{', ...' if len(others) > 5 else ''}); refusing to mix datasets"
                        ],
                    )
                _write_atomic(manifest_path, _dumps(self.manifest.to_json()))
            # 3. Clear what an interrupted run left.
            episodes_dir = root / EPISODES
            episodes_dir.mkdir(exist_ok=True)
            for p in episodes_dir.iterdir():
                if p.name.startswith(PARTIAL_PREFIX):
                    shutil.rmtree(p)
        except BaseException:
            self.close()
            raise

    def done(self) -> set[int]:
        """Indices of the episodes already written. DatasetError if one is damaged or
        comes from another run (it names the file; delete that episode folder to
        regenerate it) or if episodes/ holds folders this dataset has no place for."""
        problems: list[str] = []
        found: set[int] = set()
        for p in sorted((self.root / EPISODES).iterdir()):
            index = _parse_episode_name(p.name)
            if index is None or index >= self.manifest.episodes:
                problems.append(f"{p}: not an episode of this dataset")
                continue
            errs = _check_episode(p, index, self.manifest, None, checksums=False)
            if errs:
                problems += errs
                problems.append(f"{p}: delete this folder to regenerate the episode")
            else:
                found.add(index)
        if problems:
            raise DatasetError(self.root, problems)
        if self.manifest.complete and len(found) < self.manifest.episodes:
            self.manifest = replace(self.manifest, complete=False)
            _write_atomic(self.root / MANIFEST, _dumps(self.manifest.to_json()))
        return found

    def finish(self) -> Manifest:
        """Write samples.csv, then the manifest with ``complete: true``; checks first."""
        missing = sorted(set(range(self.manifest.episodes)) - self.done())
        if missing:
            raise DatasetError(
                self.root, [f"{self.root / EPISODES}: episodes missing: {missing[:10]}"]
            )
        prompts = {}
        for e in range(self.manifest.episodes):
            path = self.root / EPISODES / episode_dir_name(e) / EPISODE_JSON
            prompts[e] = json.loads(path.read_text(encoding="utf-8"))["prompt"]
        tmp = self.root / f".{SAMPLES_CSV}.tmp-{os.getpid()}"
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.DictWriter(
                f, fieldnames=sample_columns(self.manifest.views), lineterminator="\n"
            )
            w.writeheader()
            w.writerows(expected_rows(self.manifest, prompts))
        os.replace(tmp, self.root / SAMPLES_CSV)
        self.manifest = replace(self.manifest, complete=True)
        _write_atomic(self.root / MANIFEST, _dumps(self.manifest.to_json()))
        return self.manifest

    def close(self) -> None:
        if self._lock is not None:
            with contextlib.suppress(OSError):
                fcntl.flock(self._lock.fileno(), fcntl.LOCK_UN)
            self._lock.close()
            self._lock = None

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
