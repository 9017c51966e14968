"""The door-poses datasets' reader (the ``warp`` foresight trains on them); their
generator, which renders in the SITL's world, is ``sitl/dataset_door_poses.py``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path
from typing import Any

import numpy as np

KIND = "door-poses"
REACH_KIND = "reach-poses"


def _shards(folder: Path, kind: str) -> tuple[dict, list[dict[str, np.ndarray]]]:
    manifest_path = Path(folder) / "manifest.json"
    if not manifest_path.is_file():
        raise ValueError(f"{folder}: not a {kind} dataset (no manifest.json)")
    manifest = json.loads(manifest_path.read_text())
    if manifest.get("kind") != kind:
        raise ValueError(f"{folder}: a {manifest.get('kind')!r} dataset, expected {kind!r}")
    files = sorted((Path(folder) / "shards").glob("*.npz"))
    if not files:
        raise ValueError(f"{folder}: no shards yet (run `i2s-flight dataset {kind}` first)")
    return manifest, [dict(np.load(p)) for p in files]


def load_door_poses(folder: Path) -> dict[str, np.ndarray]:
    """Every shard of a door-poses folder, concatenated (images N x S x S x 3 uint8, ...)."""
    manifest, parts = _shards(folder, KIND)
    data = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "K"}
    data["K"] = parts[0]["K"]
    data["manifest"] = manifest  # type: ignore[assignment]
    return data


def load_reach_poses(folder: Path) -> dict[str, np.ndarray]:
    """Every shard of a reach-poses folder (``manipulation/dataset_reach_poses.py``),
    concatenated: ``images``/``next_images`` N x S x S x 3, ``overhead`` one per scene
    with ``scene_of`` (N) pointing into it, ``targets`` N x 7, ``tasks`` (index into
    ``manifest["tasks"]``), ``seeds``, ``K``."""
    manifest, parts = _shards(folder, REACH_KIND)
    data = merge_reach_parts(parts)
    data["manifest"] = manifest  # type: ignore[assignment]
    return data


def merge_reach_parts(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Scenes (or shards) concatenated, ``scene_of`` pointing into the merged ``overhead``."""
    out: dict[str, list[np.ndarray]] = {k: [] for k in parts[0] if k != "K"}
    scenes = 0
    for p in parts:
        for k in out:
            out[k].append(p[k] + scenes if k == "scene_of" else p[k])
        scenes += len(p["overhead"])
    merged = {k: np.concatenate(v) for k, v in out.items()}
    merged["K"] = parts[0]["K"]
    return merged


def generate_shards(
    out: Path,
    manifest: dict[str, Any],
    firsts: Sequence[int],
    render_shard: Callable[[tuple[int, Any, str]], tuple[int, int]],
    config: Any,
    jobs: int,
    progress: Callable[[str], None],
    what: str,
) -> int:
    """The pose sets' shared driver: refuse a folder made with another ``manifest``,
    render the shards (first seeds ``firsts``) that are missing, one after another or in
    ``jobs`` spawned processes, with ``render_shard((first, config, path))`` (a module
    function: it is pickled), and return the number of samples in the folder."""
    out.mkdir(parents=True, exist_ok=True)
    manifest_path = out / "manifest.json"
    if manifest_path.exists():
        old = json.loads(manifest_path.read_text())
        diff = sorted(k for k in set(old) | set(manifest) if old.get(k) != manifest.get(k))
        if diff:
            raise ValueError(
                f"{out}: made with other arguments ({', '.join(diff)}); use a new --out"
            )
    else:
        manifest_path.write_text(json.dumps(manifest, indent=1) + "\n")
    shards = out / "shards"
    shards.mkdir(exist_ok=True)
    todo = [f for f in firsts if not (shards / f"{f:07d}.npz").exists()]
    progress(f"{what}, {len(firsts) - len(todo)} done, {len(todo)} to render -> {out}")
    t0 = time.monotonic()
    args = [(f, config, str(shards / f"{f:07d}.npz")) for f in todo]

    def done(i: int, first: int, n: int) -> None:
        progress(f"[{i}/{len(args)}] seeds {first}+: {n} samples, {time.monotonic() - t0:.0f} s")

    if jobs <= 1:
        for i, a in enumerate(args, 1):
            done(i, *render_shard(a))
    else:
        with ProcessPoolExecutor(jobs, mp_context=get_context("spawn")) as pool:
            futures = [pool.submit(render_shard, a) for a in args]
            for i, fut in enumerate(as_completed(futures), 1):
                done(i, *fut.result())
    return sum(int(np.load(p)["seeds"].shape[0]) for p in sorted(shards.glob("*.npz")))
