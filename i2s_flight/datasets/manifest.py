"""The dataset folder's names and its manifest: the file and folder names, the
:class:`Manifest` (what the folder holds, its fingerprint), reading and writing it, and
the rows ``samples.csv`` must hold. The format as a whole: :mod:`i2s_flight.datasets.format`."""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

FORMAT_NAME = "i2s-foresight-dataset"
FORMAT_VERSION = 1
# World seeds from here on are held out for evaluation; training datasets stay below.
EVAL_SEED_START = 1_000_000
MANIFEST = "manifest.json"
SAMPLES_CSV = "samples.csv"
EPISODES = "episodes"
EPISODE_JSON = "episode.json"
LOCK = ".lock"
PARTIAL_PREFIX = ".partial-"
_MAX_PROBLEMS = 20


class DatasetError(ValueError):
    """A dataset folder that is not what it should be. ``problems``: one line per fault,
    each naming the file."""

    def __init__(self, root: Path | str, problems: Sequence[str]) -> None:
        self.root = Path(root)
        self.problems = list(problems)
        shown = self.problems[:_MAX_PROBLEMS]
        more = len(self.problems) - len(shown)
        lines = [f"dataset {self.root}: {len(self.problems)} problem(s):"]
        lines += [f"  - {p}" for p in shown]
        if more > 0:
            lines.append(f"  ... and {more} more")
        super().__init__("\n".join(lines))


# ---------------------------------------------------------------------------- names


def episode_dir_name(index: int) -> str:
    return f"{int(index):06d}"


def image_name(view: str, frame: int) -> str:
    return f"{view}_{int(frame):02d}.png"


def sample_columns(views: Sequence[str]) -> list[str]:
    """Header of samples.csv: ``input``/``target`` are main-view paths, relative to DIR;
    ``input_<view>``/``target_<view>`` the same frames of each auxiliary view."""
    cols = ["episode", "index", "seed", "prompt", "input", "target"]
    for view in views[1:]:
        cols += [f"input_{view}", f"target_{view}"]
    return cols


def _check_view_name(view: str) -> None:
    if (
        not view
        or not view.replace("_", "").isalnum()
        or not view.isascii()
        or view != view.lower()
    ):
        raise ValueError(
            f"view name {view!r}: expected lower-case letters, digits and '_' (e.g. 'overhead')"
        )
    if view in ("input", "target"):
        raise ValueError(f"view name {view!r} is reserved")


# ---------------------------------------------------------------------------- manifest


@dataclass(frozen=True)
class Manifest:
    """What a dataset folder holds (``DIR/manifest.json``).

    ``generator_args``: the generator's own arguments (JSON values), for provenance and
    for the resume check; ``fingerprint`` is derived from everything but ``episodes`` and
    ``complete``, and every ``episode.json`` repeats it.
    """

    kind: str
    prompts: tuple[str, ...]
    frames_per_episode: int
    episodes: int
    seed_start: int
    width: int
    height: int
    views: tuple[str, ...]
    generator: str
    generator_args: Mapping[str, Any] = field(default_factory=dict)
    complete: bool = False
    format: str = FORMAT_NAME
    format_version: int = FORMAT_VERSION

    def __post_init__(self) -> None:
        object.__setattr__(self, "prompts", tuple(self.prompts))
        object.__setattr__(self, "views", tuple(self.views))
        if self.frames_per_episode < 2:
            raise ValueError(
                f"Manifest.frames_per_episode: need >= 2 for one pair, got {self.frames_per_episode}"
            )
        if self.frames_per_episode > 100:
            raise ValueError(
                f"Manifest.frames_per_episode: file names hold 2 digits, got {self.frames_per_episode}"
            )
        if self.episodes < 1:
            raise ValueError(f"Manifest.episodes: need >= 1, got {self.episodes}")
        if self.seed_start < 0:
            raise ValueError(f"Manifest.seed_start: need >= 0, got {self.seed_start}")
        if not (1 <= self.width <= 4096 and 1 <= self.height <= 4096):
            raise ValueError(f"Manifest: image size {self.width}x{self.height} outside 1..4096")
        if not self.views:
            raise ValueError("Manifest.views: need at least the main view")
        for view in self.views:
            _check_view_name(view)
        if len(set(self.views)) != len(self.views):
            raise ValueError(f"Manifest.views: names repeat in {self.views}")
        if not self.prompts or not all(isinstance(p, str) and p for p in self.prompts):
            raise ValueError(f"Manifest.prompts: need non-empty strings, got {self.prompts!r}")

    @property
    def main_view(self) -> str:
        return self.views[0]

    @property
    def aux_views(self) -> tuple[str, ...]:
        return self.views[1:]

    @property
    def pairs_per_episode(self) -> int:
        return self.frames_per_episode - 1

    @property
    def seeds(self) -> range:
        return range(self.seed_start, self.seed_start + self.episodes)

    @property
    def split(self) -> str:
        """``"eval"`` if every seed is held out (>= EVAL_SEED_START), ``"train"`` if none
        is, else ``"mixed"`` (the writer refuses that)."""
        if self.seed_start >= EVAL_SEED_START:
            return "eval"
        return "train" if self.seeds[-1] < EVAL_SEED_START else "mixed"

    def seed_of(self, episode: int) -> int:
        return self.seed_start + int(episode)

    @property
    def fingerprint(self) -> str:
        """16 hex digits of SHA-256 over what shapes an episode (not ``episodes``)."""
        data = self._identity()
        data.pop("episodes")
        blob = json.dumps(data, sort_keys=True, separators=(",", ":"), default=_json_default)
        return hashlib.sha256(blob.encode()).hexdigest()[:16]

    def _identity(self) -> dict[str, Any]:
        d = {f.name: getattr(self, f.name) for f in fields(self)}
        d.pop("complete")
        d["prompts"] = list(self.prompts)
        d["views"] = list(self.views)
        d["generator_args"] = json.loads(
            json.dumps(dict(self.generator_args), default=_json_default)
        )
        return d

    def differences(self, other: Manifest) -> list[str]:
        """Fields (``generator_args.x`` for the generator's) that differ from ``other``,
        as ``"name: here X, other Y"``; ``complete`` is ignored."""
        a, b = _flatten(self._identity()), _flatten(other._identity())
        return [
            f"{k}: {a.get(k, '<absent>')!r} here, {b.get(k, '<absent>')!r} asked"
            for k in sorted(set(a) | set(b))
            if a.get(k) != b.get(k)
        ]

    def to_json(self) -> dict[str, Any]:
        d = self._identity()
        d["complete"] = self.complete
        d["split"] = self.split
        d["seeds"] = [self.seeds.start, self.seeds.stop]
        d["pairs_per_episode"] = self.pairs_per_episode
        d["fingerprint"] = self.fingerprint
        return d

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> Manifest:
        """Raises KeyError/TypeError/ValueError on a malformed manifest."""
        if data.get("format") != FORMAT_NAME:
            raise ValueError(f"format is {data.get('format')!r}, expected {FORMAT_NAME!r}")
        if data.get("format_version") != FORMAT_VERSION:
            raise ValueError(
                f"format_version is {data.get('format_version')!r}; this reader knows "
                f"{FORMAT_VERSION}"
            )
        m = cls(
            kind=str(data["kind"]),
            prompts=tuple(str(p) for p in data["prompts"]),
            frames_per_episode=int(data["frames_per_episode"]),
            episodes=int(data["episodes"]),
            seed_start=int(data["seed_start"]),
            width=int(data["width"]),
            height=int(data["height"]),
            views=tuple(str(v) for v in data["views"]),
            generator=str(data["generator"]),
            generator_args=dict(data["generator_args"]),
            complete=bool(data["complete"]),
        )
        if "fingerprint" in data and data["fingerprint"] != m.fingerprint:
            raise ValueError(
                f"fingerprint {data['fingerprint']!r} does not match the manifest's fields "
                f"({m.fingerprint!r}): the file was edited"
            )
        return m


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, (tuple, set, frozenset)):
        return list(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _dumps(data: Any) -> str:
    return json.dumps(data, indent=1, sort_keys=True, default=_json_default) + "\n"


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_text(text, encoding="utf-8")
    os.replace(tmp, path)


def read_manifest(root: Path | str) -> Manifest:
    """The manifest of ``root``; DatasetError naming the file if it is missing or bad."""
    path = Path(root) / MANIFEST
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        return Manifest.from_json(data)
    except FileNotFoundError:
        raise DatasetError(root, [f"{path}: missing (not a dataset folder)"]) from None
    except (OSError, ValueError, KeyError, TypeError) as e:
        what = f"missing field {e}" if isinstance(e, KeyError) else str(e)
        raise DatasetError(root, [f"{path}: {what}"]) from None


def expected_rows(manifest: Manifest, prompts: Mapping[int, str]) -> list[dict[str, str]]:
    """The rows samples.csv must hold (string values, as csv reads them back)."""
    rows = []
    for e in range(manifest.episodes):
        d = f"{EPISODES}/{episode_dir_name(e)}"
        for k in range(manifest.pairs_per_episode):
            row = {
                "episode": str(e),
                "index": str(k),
                "seed": str(manifest.seed_of(e)),
                "prompt": prompts[e],
                "input": f"{d}/{image_name(manifest.main_view, k)}",
                "target": f"{d}/{image_name(manifest.main_view, k + 1)}",
            }
            for view in manifest.aux_views:
                row[f"input_{view}"] = f"{d}/{image_name(view, k)}"
                row[f"target_{view}"] = f"{d}/{image_name(view, k + 1)}"
            rows.append(row)
    return rows
