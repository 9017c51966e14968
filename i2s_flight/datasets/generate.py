"""What every dataset generator shares, whatever renders it: its report, a progress bar
and SIGTERM as an interrupt (the generators: ``sitl/dataset_door.py``,
``manipulation/dataset_reach.py``).
"""

from __future__ import annotations

import contextlib
import signal
import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from i2s_flight.datasets.format import Manifest


@dataclass(frozen=True)
class GenerateReport:
    root: Path
    manifest: Manifest
    generated: tuple[int, ...]
    skipped: tuple[int, ...]
    seconds: float

    @property
    def complete(self) -> bool:
        return self.manifest.complete

    @property
    def episodes_per_s(self) -> float:
        return len(self.generated) / self.seconds if self.seconds > 0 else float("nan")


@contextlib.contextmanager
def sigterm_as_interrupt() -> Iterator[None]:
    """Raise KeyboardInterrupt on SIGTERM (main thread only), so the worker pool is shut
    down and the lock released; partial episodes are cleared by the next run."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: object) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


class ProgressBar:
    """A rich progress bar (or nothing): ``with ProgressBar(on, total, done) as advance``.
    ``label``: what is counted (the reach generator reuses it)."""

    def __init__(
        self, enabled: bool, total: int, completed: int, label: str = "door episodes"
    ) -> None:
        self.enabled, self.total, self.completed = enabled, total, completed
        self.label = label
        self._bar: Any = None

    def __enter__(self) -> Callable[[], None]:
        if not self.enabled:
            return lambda: None
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self._bar = Progress(
            TextColumn(self.label),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
        )
        self._bar.start()
        task = self._bar.add_task("render", total=self.total, completed=self.completed)
        return lambda: self._bar.advance(task)

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.stop()
