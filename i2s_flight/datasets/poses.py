"""The door-poses datasets' reader (the ``warp`` foresight trains on them); their
generator, which renders in the SITL's world, is ``sitl/dataset_door_poses.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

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
