"""The soak's own JSONL logs (``soak.jsonl``, ``gcs.jsonl``): one object per line, each
with ``kind`` and ``wall_s`` (``time.monotonic()``: one clock for every process on this
machine, so the app's flight logs, the proxy and the ground-station monitor line up).
Lines are flushed as written; :func:`read_jsonl` drops a truncated last line."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path
from typing import Any

from i2s_flight.app.flightlog import read_log, to_jsonable


class JsonlWriter:
    """Thread-safe, append-only; ``close()`` when done."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._file = open(self.path, "a", encoding="utf-8")  # noqa: SIM115 (closed in close())

    def write(self, kind: str, /, *, wall_s: float | None = None, **fields: Any) -> dict[str, Any]:
        record = {"kind": kind, "wall_s": time.monotonic() if wall_s is None else wall_s}
        record.update(to_jsonable(fields))
        line = json.dumps(record, allow_nan=False, separators=(",", ":")) + "\n"
        with self._lock:
            if not self._file.closed:
                self._file.write(line)
                self._file.flush()
        return record

    def close(self) -> None:
        with self._lock:
            self._file.close()


def read_jsonl(path: str | Path) -> list[dict[str, Any]]:
    return read_log(path)
