"""The trainer's small parts: mixed-precision choice, checkpoint names and listing, the
loss log, image <-> tensor conversion, grids, atomic writes, the progress bar."""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch

from i2s_flight.foresight.models import (
    save_model,
)
from i2s_flight.foresight.train_config import (
    CHECKPOINTS,
    LOSS_JSONL,
    MIXED_PRECISION,
    PHASES,
    STATE_FILE,
    TrainError,
)

# ---------------------------------------------------------------------------- helpers


def resolve_mixed_precision(mixed_precision: str, device: str) -> str:
    """``"no"``, ``"fp16"`` or ``"bf16"`` for ``device`` (see :class:`TrainConfig`)."""
    cuda = str(device).startswith("cuda")
    if mixed_precision == "auto":
        if not cuda:
            return "no"
        return "bf16" if torch.cuda.is_bf16_supported() else "fp16"
    if mixed_precision in ("fp16", "bf16") and not cuda:
        raise TrainError(
            f"mixed_precision {mixed_precision!r} needs a CUDA device, training runs on "
            f"{device!r}; use 'no' or 'auto'"
        )
    if mixed_precision not in ("no", "fp16", "bf16"):
        raise TrainError(
            f"mixed_precision: expected one of {MIXED_PRECISION}, got {mixed_precision!r}"
        )
    return mixed_precision


def checkpoint_name(phase: str, step: int) -> str:
    return f"{phase}-{int(step):06d}"


def list_checkpoints(out: str | Path) -> list[Path]:
    """The complete checkpoints in ``out`` (those with a ``trainer_state.pt``), oldest
    first: the VAE phase's before the UNet phase's, each by step."""
    root = Path(out) / CHECKPOINTS
    found: list[tuple[int, int, Path]] = []
    if root.is_dir():
        for d in root.iterdir():
            phase, _, num = d.name.partition("-")
            if phase in PHASES and num.isdigit() and (d / STATE_FILE).is_file():
                found.append((PHASES.index(phase), int(num), d))
    return [d for _, _, d in sorted(found)]


def latest_checkpoint(out: str | Path) -> Path | None:
    found = list_checkpoints(out)
    return found[-1] if found else None


def read_loss_log(out: str | Path) -> list[dict[str, Any]]:
    """Every record of ``OUT/loss.jsonl`` (empty if there is none)."""
    path = Path(out) / LOSS_JSONL
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line]


def _seed_for(seed: int, phase: str, micro: int) -> int:
    """A 63-bit seed for micro-batch ``micro`` of ``phase`` (independent streams)."""
    tag = PHASES.index(phase) if phase in PHASES else len(PHASES)
    state = np.random.SeedSequence([int(seed), tag, int(micro)]).generate_state(2, np.uint32)
    return (int(state[0]) << 31) ^ int(state[1])


def _to_tensor(images: Sequence[np.ndarray], device: torch.device) -> torch.Tensor:
    """HxWx3 uint8 RGB images to a (B, 3, H, W) float32 batch in [-1, 1] (the same values
    ``VaeImageProcessor.preprocess`` gives the pipeline at inference)."""
    a = np.stack([np.asarray(im) for im in images]).astype(np.float32)
    t = torch.from_numpy(a).permute(0, 3, 1, 2).contiguous()
    return (t / 127.5 - 1.0).to(device)


def _to_uint8(x: torch.Tensor) -> list[np.ndarray]:
    """(B, 3, H, W) in [-1, 1] to HxWx3 uint8 images."""
    a = ((x.detach().float().clamp(-1, 1) + 1.0) * 127.5 + 0.5).to(torch.uint8)
    return [np.ascontiguousarray(im) for im in a.permute(0, 2, 3, 1).cpu().numpy()]


def _grid(rows: Sequence[Sequence[np.ndarray]], pad: int = 2) -> np.ndarray:
    """Images (all the same size) in rows and columns, with a white gap between them."""
    h, w = rows[0][0].shape[:2]
    n_cols = max(len(r) for r in rows)
    out = np.full((len(rows) * (h + pad) - pad, n_cols * (w + pad) - pad, 3), 255, np.uint8)
    for i, row in enumerate(rows):
        for j, im in enumerate(row):
            out[i * (h + pad) : i * (h + pad) + h, j * (w + pad) : j * (w + pad) + w] = im
    return out


@contextlib.contextmanager
def _no_library_progress_bars() -> Any:
    """transformers' and diffusers' own tqdm bars (e.g. "Writing model shards" at every
    checkpoint) off for the block, as they were after it."""
    import diffusers.utils.logging as dlog
    import transformers.utils.logging as tlog

    was = (tlog.is_progress_bar_enabled(), dlog.is_progress_bar_enabled())
    tlog.disable_progress_bar()
    dlog.disable_progress_bar()
    try:
        yield
    finally:
        if was[0]:
            tlog.enable_progress_bar()
        if was[1]:
            dlog.enable_progress_bar()


def _save(pipe: Any, directory: Path) -> None:
    with _no_library_progress_bars():
        save_model(pipe, directory)


def _write_atomic_bytes(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_bytes(data)
    os.replace(tmp, path)


class _Progress:
    """A rich progress bar per phase with the loss (a running mean over 20 steps) and the
    learning rate; nothing when disabled."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self._bar: Any = None
        self._task: Any = None
        self._recent: list[float] = []

    def __enter__(self) -> _Progress:
        if self.enabled:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self._bar = Progress(
                TextColumn("[bold]{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("loss {task.fields[loss]}"),
                TextColumn("lr {task.fields[lr]}"),
                TextColumn("{task.fields[rate]}"),
                TimeElapsedColumn(),
                TimeRemainingColumn(),
            )
            self._bar.__enter__()
        return self

    def start(self, phase: str, total: int, done: int) -> None:
        self._recent = []
        self._t0, self._n0 = time.perf_counter(), done
        if self._bar is not None:
            self._task = self._bar.add_task(
                phase, total=total, completed=done, loss="-", lr="-", rate=""
            )

    def advance(self, rec: dict[str, Any]) -> None:
        self._recent = [*self._recent[-19:], rec["loss"]]
        if self._bar is not None:
            dt = time.perf_counter() - self._t0
            rate = (rec["step"] - self._n0) / dt if dt > 0 else 0.0
            self._bar.update(
                self._task,
                completed=rec["step"],
                loss=f"{np.mean(self._recent):.4f}",
                lr=f"{rec['lr']:.2e}",
                rate=f"{rate:.2f} step/s",
            )

    def __exit__(self, *exc: object) -> None:
        if self._bar is not None:
            self._bar.__exit__(None, None, None)
