"""Resident memory of the app (this process) and the shim, sampled every few seconds."""

from __future__ import annotations

import asyncio
import os
from collections.abc import Callable
from pathlib import Path

from soak.jsonl import JsonlWriter


def rss_mb(pid: int | None = None) -> float | None:
    """VmRSS of ``pid`` (default: this process) in MB (2**20 bytes); None if it is gone."""
    path = Path(f"/proc/{pid if pid is not None else 'self'}/status")
    try:
        text = path.read_text()
    except OSError:
        return None
    for line in text.splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0  # kB
    return None


async def sample_rss(out: JsonlWriter, period_s: float, shim_pid: Callable[[], int | None]) -> None:
    """Write one ``rss`` record every ``period_s`` until cancelled."""
    while True:
        pid = shim_pid()
        out.write(
            "rss",
            app_pid=os.getpid(),
            app_mb=rss_mb(),
            shim_pid=pid,
            shim_mb=rss_mb(pid) if pid is not None else None,
        )
        await asyncio.sleep(period_s)
