"""Reading a dataset: its (input, target) pairs (:func:`read_samples`) and the
:class:`ForesightDataset` (and the door's) that loads them."""

from __future__ import annotations

import csv
import json
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from i2s_flight.datasets.images import read_png
from i2s_flight.datasets.manifest import (
    EPISODE_JSON,
    EPISODES,
    MANIFEST,
    SAMPLES_CSV,
    DatasetError,
    Manifest,
    episode_dir_name,
    image_name,
    read_manifest,
)
from i2s_flight.datasets.validation import validate

# ---------------------------------------------------------------------------- reading


@dataclass(frozen=True)
class SampleRow:
    """One line of samples.csv, paths absolute."""

    episode: int
    index: int
    seed: int
    prompt: str
    input_path: Path
    target_path: Path
    aux_input_paths: Mapping[str, Path]
    aux_target_paths: Mapping[str, Path]


@dataclass(frozen=True)
class Sample:
    """One (input, target) pair: main-view frames ``index`` and ``index + 1`` of an
    episode (HxWx3 uint8 RGB), the prompt, and the same frames of the auxiliary views."""

    input_rgb: np.ndarray
    target_rgb: np.ndarray
    prompt: str
    episode: int
    index: int
    seed: int
    aux_input_rgb: Mapping[str, np.ndarray] = field(default_factory=dict)
    aux_target_rgb: Mapping[str, np.ndarray] = field(default_factory=dict)


def read_samples(root: Path | str, manifest: Manifest | None = None) -> list[SampleRow]:
    """The rows of ``DIR/samples.csv`` with absolute paths (no validation)."""
    root = Path(root)
    m = manifest or read_manifest(root)
    out = []
    with open(root / SAMPLES_CSV, newline="", encoding="utf-8") as f:
        for r in csv.DictReader(f):
            out.append(
                SampleRow(
                    episode=int(r["episode"]),
                    index=int(r["index"]),
                    seed=int(r["seed"]),
                    prompt=r["prompt"],
                    input_path=root / r["input"],
                    target_path=root / r["target"],
                    aux_input_paths={v: root / r[f"input_{v}"] for v in m.aux_views},
                    aux_target_paths={v: root / r[f"target_{v}"] for v in m.aux_views},
                )
            )
    return out


class ForesightDataset:
    """(input, target, prompt[, aux views]) pairs of a dataset folder, as uint8 arrays.

    Opening validates the folder (:func:`validate`; ``checksums=True`` also hashes every
    file). ``size``: resize every image to ``size`` (int: square, or ``(width, height)``)
    with area averaging when shrinking. ``aux_views``: which auxiliary views to load
    (default: all in the manifest; ``()`` for none). Indexing ``ds[i]`` gives a
    :class:`Sample`; ``ds.rows`` the paths, for loaders that read files themselves.
    """

    kind: str | None = None  # subclasses pin the dataset kind

    def __init__(
        self,
        root: Path | str,
        *,
        size: int | tuple[int, int] | None = None,
        aux_views: Sequence[str] | None = None,
        checksums: bool = False,
    ) -> None:
        self.root = Path(root)
        self.manifest = validate(self.root, checksums=checksums)
        if self.kind is not None and self.manifest.kind != self.kind:
            raise DatasetError(
                self.root,
                [f"{self.root / MANIFEST}: kind is {self.manifest.kind!r}, expected {self.kind!r}"],
            )
        if isinstance(size, int):
            size = (size, size)
        self.size: tuple[int, int] | None = size
        views = self.manifest.aux_views if aux_views is None else tuple(aux_views)
        unknown = [v for v in views if v not in self.manifest.aux_views]
        if unknown:
            raise ValueError(
                f"ForesightDataset: aux views {unknown} not in {list(self.manifest.aux_views)}"
            )
        self.aux_views: tuple[str, ...] = views
        self.rows = read_samples(self.root, self.manifest)

    def __len__(self) -> int:
        return len(self.rows)

    def __iter__(self) -> Iterator[Sample]:
        for i in range(len(self)):
            yield self[i]

    def load(self, path: Path) -> np.ndarray:
        """One image of this dataset as HxWx3 uint8 RGB, resized to ``size``."""
        rgb = read_png(path)
        if self.size is not None and (rgb.shape[1], rgb.shape[0]) != self.size:
            shrink = self.size[0] * self.size[1] < rgb.shape[0] * rgb.shape[1]
            rgb = cv2.resize(
                rgb, self.size, interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR
            )
        return rgb

    def __getitem__(self, i: int) -> Sample:
        r = self.rows[i]
        return Sample(
            input_rgb=self.load(r.input_path),
            target_rgb=self.load(r.target_path),
            prompt=r.prompt,
            episode=r.episode,
            index=r.index,
            seed=r.seed,
            aux_input_rgb={v: self.load(r.aux_input_paths[v]) for v in self.aux_views},
            aux_target_rgb={v: self.load(r.aux_target_paths[v]) for v in self.aux_views},
        )

    def frames(self, episode: int, view: str | None = None) -> list[np.ndarray]:
        """All frames of one episode in one view (default: the main view)."""
        view = view or self.manifest.main_view
        if view not in self.manifest.views:
            raise ValueError(f"frames: view {view!r} not in {list(self.manifest.views)}")
        d = self.root / EPISODES / episode_dir_name(episode)
        return [self.load(d / image_name(view, k)) for k in range(self.manifest.frames_per_episode)]

    def episode_info(self, episode: int) -> dict[str, Any]:
        """The episode.json of one episode (its ``info`` holds the generator's record)."""
        path = self.root / EPISODES / episode_dir_name(episode) / EPISODE_JSON
        data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
        return data


class DoorDataset(ForesightDataset):
    """A :class:`ForesightDataset` that must be of kind ``"door"``."""

    kind = "door"
