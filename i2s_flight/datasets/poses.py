"""The door-poses datasets' reader (the ``warp`` foresight trains on them); their
generator, which renders in the SITL's world, is ``sitl/dataset_door_poses.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

KIND = "door-poses"


def load_door_poses(folder: Path) -> dict[str, np.ndarray]:
    """Every shard of a door-poses folder, concatenated (images N x S x S x 3 uint8, ...)."""
    manifest_path = Path(folder) / "manifest.json"
    if not manifest_path.is_file():
        raise ValueError(f"{folder}: not a door-poses dataset (no manifest.json)")
    manifest = json.loads(manifest_path.read_text())
    if manifest.get("kind") != KIND:
        raise ValueError(f"{folder}: a {manifest.get('kind')!r} dataset, expected {KIND!r}")
    files = sorted((Path(folder) / "shards").glob("*.npz"))
    if not files:
        raise ValueError(f"{folder}: no shards yet (run `i2s-flight dataset door-poses` first)")
    parts = [dict(np.load(p)) for p in files]
    data = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k != "K"}
    data["K"] = parts[0]["K"]
    data["manifest"] = manifest  # type: ignore[assignment]
    return data
