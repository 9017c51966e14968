"""Resident memory of the app (this process) and the shim, sampled every few seconds."""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import gc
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


def _malloc_trim() -> None:
    """glibc's ``malloc_trim(0)``: give freed heap pages back to the OS (absent elsewhere)."""
    name = ctypes.util.find_library("c")
    if name is None:
        return
    try:
        trim = ctypes.CDLL(name).malloc_trim
    except (OSError, AttributeError):
        return
    trim(0)


def idle_rss_mb() -> float | None:
    """This process's RSS between missions, after a full garbage collection and a heap trim:
    what it retains, without the pages a fragmented heap keeps but no object holds. (Never
    during a flight: a collection can take a tenth of a second.)"""
    gc.collect()
    _malloc_trim()
    return rss_mb()
