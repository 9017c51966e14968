"""The on-disk format of foresight datasets: sequences of frames, read as (input, target)
pairs of consecutive frames with a prompt. Full description: docs/datasets.md.

Layout of a dataset folder ``DIR``::

    DIR/manifest.json              what the folder holds (kind, views, size, seeds, args)
    DIR/episodes/000000/           one folder per episode, named by its index
        front_00.png ...           view "front", frames 00..n-1 (RGB PNG)
        overhead_00.png ...        an auxiliary view, same frame numbers (if any)
        episode.json               seed, prompt, file sizes and SHA-256, generator info
    DIR/samples.csv                one row per (input, target) pair, written last

Rules the writer keeps and :func:`validate` checks:

1. ``manifest["views"][0]`` is the main view; the others are auxiliary views. Every view
   has ``frames_per_episode`` PNGs of ``width x height`` in every episode.
2. Episode ``i`` has seed ``seed_start + i``; seeds ``>= EVAL_SEED_START`` are held out
   for evaluation (``split: "eval"``), training sets stay below it.
3. Episodes appear atomically: written into ``episodes/.partial-000123-<pid>/`` and
   renamed, so a folder named ``000123`` is complete. ``episode.json`` carries the
   manifest's ``fingerprint`` (hash of everything that shapes an episode), so an episode
   from another run (other args, other code version) is detected, not mixed in.
4. ``samples.csv`` and ``complete: true`` in the manifest are written only after every
   episode exists. A reader refuses an incomplete folder.

Pair ``k`` of an episode is (frame ``k``, frame ``k + 1``), k = 0..n-2, so the input of
pair ``k + 1`` is the target of pair ``k``.
"""

from __future__ import annotations

import contextlib
import csv
import fcntl
import hashlib
import json
import os
import shutil
import struct
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import IO, Any

import cv2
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
_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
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


# ---------------------------------------------------------------------------- images


def encode_png(rgb: np.ndarray) -> bytes:
    """PNG bytes of an HxWx3 uint8 RGB image (deterministic: same pixels, same bytes)."""
    a = np.asarray(rgb)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"encode_png: expected HxWx3 uint8, got {a.shape} {a.dtype}")
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(a[:, :, ::-1]))
    if not ok:
        raise ValueError("encode_png: OpenCV could not encode the image")
    return buf.tobytes()


def read_png(path: Path | str) -> np.ndarray:
    """HxWx3 uint8 RGB; ValueError naming the file if it does not decode."""
    data = np.fromfile(str(path), dtype=np.uint8)
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if bgr is None:
        raise ValueError(f"{path}: not a readable PNG")
    return np.ascontiguousarray(bgr[:, :, ::-1])


def png_size(path: Path | str) -> tuple[int, int]:
    """(width, height) from the PNG header, without decoding."""
    with open(path, "rb") as f:
        head = f.read(24)
    if len(head) < 24 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise ValueError(f"{path}: not a PNG file")
    w, h = struct.unpack(">II", head[16:24])
    return int(w), int(h)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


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
