"""A run's folder: ``<root>/<timestamp>_<name>/`` with its flight log, images, summary
and plots (split from :mod:`i2s_flight.app.flightlog`, which writes the log itself)."""

from __future__ import annotations

import json
import os
import re
from collections.abc import Callable, Mapping
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from i2s_flight.app.flightlog import LOG_NAME, SUMMARY_NAME, FlightLog, to_jsonable

_SAFE_NAME = re.compile(r"[^A-Za-z0-9_.-]+")


class RunFolder:
    """``<root>/<timestamp>_<name>/`` with the flight log, images, summary and plots.

    ``root`` is the folder that holds the runs (usually ``runs``); ``now`` stamps the
    folder name (default: local time now). Two runs started in the same second get
    ``_2``, ``_3``, ... suffixes.
    """

    def __init__(self, root: str | Path, name: str, *, now: datetime | None = None) -> None:
        slug = _SAFE_NAME.sub("-", name).strip("-.") or "run"
        stamp = (now or datetime.now()).strftime("%Y%m%d-%H%M%S")
        root = Path(root)
        root.mkdir(parents=True, exist_ok=True)
        base = f"{stamp}_{slug}"
        for n in range(1, 10_000):
            path = root / (base if n == 1 else f"{base}_{n}")
            try:
                path.mkdir()
            except FileExistsError:
                continue
            break
        else:  # pragma: no cover
            raise FileExistsError(f"RunFolder: no free folder name for {root / base}")
        self.path = path
        self.name = slug
        self.image_listeners: list[Callable[[Path, np.ndarray], None]] = []

    @classmethod
    def existing(cls, path: str | Path) -> RunFolder:
        """A run folder that is already on disk (to read or plot it)."""
        p = Path(path)
        if not p.is_dir():
            raise FileNotFoundError(f"RunFolder: no such folder {p}")
        run = cls.__new__(cls)
        run.path = p
        run.name = p.name.split("_", 1)[-1]
        run.image_listeners = []
        return run

    @property
    def log_path(self) -> Path:
        return self.path / LOG_NAME

    @property
    def summary_path(self) -> Path:
        return self.path / SUMMARY_NAME

    def open_log(
        self, *, clock: Callable[[], float] | None = None, fsync_every: int = 20
    ) -> FlightLog:
        return FlightLog(self.log_path, clock=clock, fsync_every=fsync_every)

    def save_image(self, subfolder: str, name: str, image: np.ndarray, *, rgb: bool = True) -> Path:
        """Write ``images/<subfolder>/<name>.png`` and return its path relative to the run.

        ``image``: HxWx3 uint8 (RGB unless ``rgb=False``), HxW uint8 or HxW uint16.
        Encodes and writes here (a few ms): from the event loop, call it in a thread
        (``await asyncio.to_thread(run.save_image, ...)``).
        """
        import cv2  # lazy: cv2 is slow to import and only needed here

        sub = Path(subfolder)
        if sub.is_absolute() or ".." in sub.parts:
            raise ValueError(f"RunFolder.save_image: subfolder must be relative, got {subfolder!r}")
        if _SAFE_NAME.search(name) or not name:
            raise ValueError(f"RunFolder.save_image: name must be [A-Za-z0-9_.-]+, got {name!r}")
        img = np.asarray(image)
        if img.ndim == 3 and img.shape[2] == 3 and img.dtype == np.uint8:
            out = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if rgb else img
        elif img.ndim == 2 and img.dtype in (np.uint8, np.uint16):
            out = img
        else:
            raise ValueError(
                "RunFolder.save_image: expected HxWx3 uint8, HxW uint8 or HxW uint16, "
                f"got shape {img.shape} dtype {img.dtype}"
            )
        rel = Path("images") / sub / (name if name.endswith(".png") else f"{name}.png")
        full = self.path / rel
        full.parent.mkdir(parents=True, exist_ok=True)
        if not cv2.imwrite(str(full), np.ascontiguousarray(out)):
            raise OSError(f"RunFolder.save_image: cv2.imwrite failed for {full}")
        for listener in self.image_listeners:  # the live recording's tap: it only queues
            listener(rel, img)
        return rel

    def write_summary(self, summary: Mapping[str, Any]) -> Path:
        """Write ``summary.json`` atomically (a reader sees the old or the new one)."""
        tmp = self.summary_path.with_suffix(".json.tmp")
        with open(tmp, "w", encoding="utf-8") as f:
            json.dump(to_jsonable(dict(summary)), f, indent=2, allow_nan=False)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, self.summary_path)
        return self.summary_path

    def read_summary(self) -> dict[str, Any]:
        with open(self.summary_path, encoding="utf-8") as f:
            data: dict[str, Any] = json.load(f)
        return data
