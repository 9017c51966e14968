"""Foresight datasets: the on-disk format and its reader (:mod:`.format`, no simulator
needed) and the generators that write it (:mod:`.door`, which needs PyBullet and is
imported only when used). Format description: docs/datasets.md.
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
