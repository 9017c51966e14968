"""Foresight datasets: the on-disk format and its reader (:mod:`.format`, no simulator
needed), the door-poses reader (:mod:`.poses`) and what the generators share
(:mod:`.generate`). The generators live next to what renders them:
``sitl/dataset_door.py``, ``sitl/dataset_door_poses.py``, ``manipulation/dataset_reach.py``.
Format description: docs/datasets.md.
"""

from __future__ import annotations

from i2s_flight.datasets.format import (
    EVAL_SEED_START,
    FORMAT_NAME,
    FORMAT_VERSION,
    DatasetError,
    DatasetWriter,
    DoorDataset,
    ForesightDataset,
    Manifest,
    Sample,
    SampleRow,
    read_manifest,
    read_samples,
    validate,
    write_episode,
)

__all__ = [
    "EVAL_SEED_START",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "DatasetError",
    "DatasetWriter",
    "DoorDataset",
    "ForesightDataset",
    "Manifest",
    "Sample",
    "SampleRow",
    "read_manifest",
    "read_samples",
    "validate",
    "write_episode",
]
