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

Where the parts are: names and the manifest in :mod:`~i2s_flight.datasets.manifest`, PNG
helpers in :mod:`~i2s_flight.datasets.images`, writing in :mod:`~i2s_flight.datasets.writer`,
validation in :mod:`~i2s_flight.datasets.validation`, reading in
:mod:`~i2s_flight.datasets.reader`; this module re-exports them
(callers import from here).
"""

from __future__ import annotations

from i2s_flight.datasets.images import encode_png, png_size, read_png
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
    episode_dir_name,
    expected_rows,
    image_name,
    read_manifest,
    sample_columns,
)
from i2s_flight.datasets.reader import (
    DoorDataset,
    ForesightDataset,
    Sample,
    SampleRow,
    read_samples,
)
from i2s_flight.datasets.validation import validate
from i2s_flight.datasets.writer import DatasetWriter, write_episode

# The format's public names, wherever they live; callers import them from here.
__all__ = [
    "DatasetError",
    "DatasetWriter",
    "DoorDataset",
    "EPISODES",
    "EPISODE_JSON",
    "EVAL_SEED_START",
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "ForesightDataset",
    "LOCK",
    "MANIFEST",
    "Manifest",
    "PARTIAL_PREFIX",
    "SAMPLES_CSV",
    "Sample",
    "SampleRow",
    "encode_png",
    "episode_dir_name",
    "expected_rows",
    "image_name",
    "png_size",
    "read_manifest",
    "read_png",
    "read_samples",
    "sample_columns",
    "validate",
    "write_episode",
]
