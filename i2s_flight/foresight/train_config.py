"""What a foresight training run takes and gives: :class:`TrainConfig` (checked when made),
:class:`TrainReport`, :class:`TrainError`, and the names of the files a run writes.
The trainer is :mod:`i2s_flight.foresight.train`."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from i2s_flight.foresight.models import (
    MODEL_CONFIGS,
)

DEFAULT_VAE_STEPS = 2000
LR_SCHEDULES = ("constant", "cosine")
MIXED_PRECISION = ("auto", "no", "fp16", "bf16")
PHASES = ("vae", "unet")
CHECKPOINTS = "checkpoints"
STATE_FILE = "trainer_state.pt"
STATE_VERSION = 1
LOSS_JSONL = "loss.jsonl"
ENCODE_CHUNK = 16  # images per VAE call when the latent cache fills
CONFIG_JSON = "train_config.json"
# Guidance of the validation subgoals: the paper's test-time values.
VALIDATION_TEXT_GUIDANCE = 7.5
VALIDATION_IMAGE_GUIDANCE = 1.5

# Fields that shape the loss curve: a resumed run must keep them (``steps`` too with a
# cosine schedule). The others (steps, budgets, intervals, progress) may change.
_CURVE_FIELDS = (
    "data", "init", "config", "image_size", "aux_views", "batch_size", "grad_accum", "lr",
    "warmup_steps", "lr_schedule", "conditioning_dropout", "max_grad_norm", "weight_decay",
    "adam_betas", "adam_eps", "vae_steps", "vae_lr", "vae_batch_size", "kl_weight", "seed",
)  # fmt: skip


class TrainError(ValueError):
    """A training run that cannot start or go on (the message names the field or file)."""


@dataclass(frozen=True)
class TrainConfig:
    """One training run. Defaults are the paper's fine-tuning recipe (30,000 steps, lr
    5e-5, 500 warm-up steps, batch 4 x 4 accumulation, 256 x 256, conditioning dropout
    0.05) and diffusers' AdamW / clipping defaults.

    ``init``: a model folder to fine-tune, else a random model of ``config``.
    ``vae_steps``: autoencoder steps before the UNet phase (None: :data:`DEFAULT_VAE_STEPS`
    from scratch, 0 with ``init``); ``vae_batch_size`` None: ``batch_size``.
    ``aux_views``: the dataset's auxiliary views to condition on, in order (None: all).
    ``mixed_precision``: ``"auto"`` is bf16 on a CUDA device that has it, else fp16 on CUDA,
    ``"no"`` on the CPU; fp16/bf16 need CUDA. ``max_minutes``: stop (checkpoint and final
    model included) once this much wall time has gone, whatever ``steps`` says.
    ``checkpoint_every`` / ``validate_every``: in optimiser steps, 0 to disable (a
    checkpoint is always written at the end). ``resume``: go on from the latest checkpoint
    in ``out`` (start afresh if there is none)."""

    data: str | Path
    out: str | Path
    init: str | Path | None = None
    config: str = "small"
    steps: int = 30_000
    lr: float = 5e-5
    warmup_steps: int = 500
    lr_schedule: str = "constant"
    batch_size: int = 4
    grad_accum: int = 4
    image_size: int = 256
    conditioning_dropout: float = 0.05
    max_grad_norm: float = 1.0
    weight_decay: float = 1e-2
    adam_betas: tuple[float, float] = (0.9, 0.999)
    adam_eps: float = 1e-8
    aux_views: tuple[str, ...] | None = None
    vae_steps: int | None = None
    vae_lr: float = 2e-4
    vae_batch_size: int | None = None
    kl_weight: float = 1e-6
    mixed_precision: str = "auto"
    device: str = "auto"
    seed: int = 0
    checkpoint_every: int = 1000
    keep_checkpoints: int = 2
    validate_every: int = 1000
    validation_samples: int = 4
    validation_inference_steps: int = 20
    max_minutes: float | None = None
    resume: bool = False
    cache_latents: bool = True
    progress: bool = True

    def __post_init__(self) -> None:
        if self.aux_views is not None:
            object.__setattr__(self, "aux_views", tuple(self.aux_views))
        object.__setattr__(self, "adam_betas", tuple(float(b) for b in self.adam_betas))
        if self.init is None and self.config not in MODEL_CONFIGS:
            raise TrainError(
                f"TrainConfig.config: unknown {self.config!r}; known: {', '.join(MODEL_CONFIGS)}"
            )
        positive = ("batch_size", "grad_accum", "image_size", "validation_inference_steps")
        for name in positive:
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise TrainError(
                    f"TrainConfig.{name}: expected an int >= 1, got {getattr(self, name)!r}"
                )
        non_negative = ("steps", "warmup_steps", "checkpoint_every", "validate_every",
                        "validation_samples", "keep_checkpoints", "seed")  # fmt: skip
        for name in non_negative:
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 0):
                raise TrainError(
                    f"TrainConfig.{name}: expected an int >= 0, got {getattr(self, name)!r}"
                )
        if self.vae_steps is not None and not (
            isinstance(self.vae_steps, int) and self.vae_steps >= 0
        ):
            raise TrainError(
                f"TrainConfig.vae_steps: expected None or an int >= 0, got {self.vae_steps!r}"
            )
        if self.vae_batch_size is not None and self.vae_batch_size < 1:
            raise TrainError(
                f"TrainConfig.vae_batch_size: expected >= 1, got {self.vae_batch_size!r}"
            )
        for name in ("lr", "vae_lr"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise TrainError(
                    f"TrainConfig.{name}: expected a finite value > 0, got {getattr(self, name)!r}"
                )
        if not 0.0 <= self.conditioning_dropout <= 1.0 / 3.0:
            raise TrainError(
                "TrainConfig.conditioning_dropout: expected 0..1/3 (3q of the batch lose a "
                f"condition), got {self.conditioning_dropout!r}"
            )
        if self.lr_schedule not in LR_SCHEDULES:
            raise TrainError(
                f"TrainConfig.lr_schedule: expected one of {LR_SCHEDULES}, got {self.lr_schedule!r}"
            )
        if self.mixed_precision not in MIXED_PRECISION:
            raise TrainError(
                f"TrainConfig.mixed_precision: expected one of {MIXED_PRECISION}, got "
                f"{self.mixed_precision!r}"
            )
        if self.max_minutes is not None and not self.max_minutes > 0:
            raise TrainError(
                f"TrainConfig.max_minutes: expected > 0 or None, got {self.max_minutes!r}"
            )
        for name in ("max_grad_norm", "kl_weight", "weight_decay"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise TrainError(
                    f"TrainConfig.{name}: expected a finite value >= 0, got {getattr(self, name)!r}"
                )

    @property
    def resolved_vae_steps(self) -> int:
        if self.vae_steps is not None:
            return self.vae_steps
        return 0 if self.init is not None else DEFAULT_VAE_STEPS

    def to_json(self) -> dict[str, Any]:
        """JSON values (paths as resolved strings), as ``train_config.json`` holds them."""
        d = asdict(self)
        for key in ("data", "out", "init"):
            if d[key] is not None:
                d[key] = str(Path(d[key]).resolve())
        d["adam_betas"] = list(self.adam_betas)
        d["aux_views"] = None if self.aux_views is None else list(self.aux_views)
        d["vae_steps"] = self.resolved_vae_steps
        return d


@dataclass
class TrainReport:
    """What :func:`train_foresight` did. ``history``: this run's records of ``loss.jsonl``
    (``{"phase", "step", "loss", "lr", ...}`` per optimiser step, ``{"phase": "validation",
    ...}`` per validation). ``stopped``: ``"done"`` or ``"time budget"``."""

    out: Path
    model_dir: Path
    step: int
    vae_step: int
    stopped: str
    seconds: float
    history: list[dict[str, Any]] = field(default_factory=list)
    resumed_from: Path | None = None
    precision: str = "no"
    device: str = "cpu"
    process: int = 0  # this process's index under `accelerate launch` (0: the main one)
    processes: int = 1

    def losses(self, phase: str = "unet") -> list[float]:
        return [r["loss"] for r in self.history if r.get("phase") == phase and "loss" in r]

    def steps_per_s(self, phase: str = "unet") -> float:
        """Optimiser steps per second of wall time in this run's ``phase`` (validation and
        checkpoint time included), NaN without at least two steps."""
        recs = [r for r in self.history if r.get("phase") == phase and "loss" in r]
        if len(recs) < 2:
            return math.nan
        dt = recs[-1]["time_s"] - recs[0]["time_s"]
        return (len(recs) - 1) / dt if dt > 0 else math.nan
