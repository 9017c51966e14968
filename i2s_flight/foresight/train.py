"""Fine-tuning the ``ip2p`` foresight: diffusers' ``train_instruct_pix2pix`` recipe on a
foresight dataset folder (docs/datasets.md), written for one process and one device.

``train_foresight(TrainConfig(data=DIR, out=OUT, ...))`` (or ``i2s-flight train-foresight``):

1. **Model.** ``init``: a folder written by :func:`~i2s_flight.foresight.models.save_model`
   (:func:`~i2s_flight.foresight.models.load_model`); if the data has more auxiliary views
   than the model, ``conv_in`` is widened with zero-initialised new channels
   (:func:`~i2s_flight.foresight.models.widen_conv_in`), so the model starts out ignoring
   them. Without ``init``: a random model built from ``config`` ("tiny", "small") with the
   project's own tokenizer (:func:`~i2s_flight.foresight.models.build_pipeline`).
2. **VAE phase** (``vae_steps``; default :data:`DEFAULT_VAE_STEPS` from scratch, 0 with
   ``init``). A random VAE decodes nothing meaningful, so a model trained from scratch
   first trains its whole VAE (encoder and decoder) as an autoencoder on every image of
   the dataset (all views, inputs and targets): L1 reconstruction plus ``kl_weight`` x KL,
   the per-pixel form of latent diffusion's ``1e-6`` weighting (no perceptual or GAN loss,
   so reconstructions are blurrier than Stable Diffusion's). Then its ``scaling_factor`` is
   set to ``1 / std`` of the latents on the data (as Stable Diffusion's 0.18215 was found)
   and the VAE is frozen.
3. **UNet phase** (``steps``; the paper's recipe by default). Per micro-batch, as in
   diffusers' script:

   - target latents = VAE sample of the target frame x ``scaling_factor``;
   - condition = ``cat([main input, aux inputs...])`` latents, the distribution's mode,
     unscaled (:func:`~i2s_flight.foresight.multiview.encode_condition_latents`);
   - ``t ~ U{0 .. num_train_timesteps - 1}``, noise ~ N(0, 1), DDPM ``add_noise``;
   - conditioning dropout ``q``: ``r < 2q`` replaces the prompt by the empty prompt's
     embedding, ``q <= r < 3q`` zeroes the whole image condition (all views);
   - loss = MSE between the UNet's output and the noise (epsilon; the velocity for a
     ``v_prediction`` scheduler).

   AdamW on the UNet only (the text encoder and the VAE stay frozen; the text encoder of a
   model from scratch is random but still tells prompts apart), linear warm-up then constant
   (or cosine), gradient accumulation, gradient-norm clipping. On CUDA, mixed precision:
   ``torch.autocast`` in float16 with a ``GradScaler``, or bfloat16; weights stay float32.
   The VAE being frozen, each image's latent distribution is computed once and kept
   (``cache_latents``); a sample is still drawn from it every time.
4. **Checkpoints** every ``checkpoint_every`` steps and at the end:
   ``OUT/checkpoints/<phase>-<step>/`` holds the model folder (``save_model``) and
   ``trainer_state.pt`` (optimiser, LR schedule, grad scaler, step). ``resume=True`` goes on
   from the latest one. Every random draw of micro-batch ``m`` (data order, noise, ``t``,
   dropout) comes from generators seeded with ``(seed, phase, m)``, so a resumed run
   continues the very loss curve an uninterrupted run would have drawn.
5. **Validation** every ``validate_every`` steps: subgoals for ``validation_samples`` fixed
   pairs, saved as ``OUT/validation/unet-<step>.png`` (a row per pair: input | aux inputs |
   target | generated), and their photometric error to the target in ``OUT/loss.jsonl``.
6. **Outputs.** ``OUT/loss.jsonl`` (a line per optimiser step and per validation),
   ``OUT/model/`` (the final model: ``IP2PForesight(OUT / "model")`` loads it),
   ``OUT/train_config.json``.
"""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import shutil
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from i2s_flight.datasets.format import ForesightDataset, SampleRow, encode_png, read_png
from i2s_flight.foresight.ip2p import resize_rgb
from i2s_flight.foresight.models import (
    MODEL_CONFIGS,
    load_model,
    make_scheduler,
    resolve_device,
    save_model,
    unet_in_channels,
    widen_conv_in,
)

log = logging.getLogger(__name__)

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


# ---------------------------------------------------------------------------- trainer


class _Trainer:
    def __init__(self, cfg: TrainConfig) -> None:
        self.cfg = cfg
        self.out = Path(cfg.out)
        self.device = torch.device(resolve_device(cfg.device))
        self.precision = resolve_mixed_precision(cfg.mixed_precision, str(self.device))
        self.amp_dtype = {"fp16": torch.float16, "bf16": torch.bfloat16}.get(self.precision)
        self.vae_steps = cfg.resolved_vae_steps
        self.vae_batch = cfg.vae_batch_size or cfg.batch_size
        self.history: list[dict[str, Any]] = []
        self.t0 = time.perf_counter()
        self.elapsed_before = 0.0  # wall time of the runs this one resumes
        self.step = 0
        self.vae_step = 0
        self.vae_calibrated = False
        self.latents: dict[str, torch.Tensor] = {}
        self._perms: dict[tuple[str, int], np.ndarray] = {}
        self._bad_losses = 0

    # ------------------------------------------------------------ setup

    def _open_data(self) -> None:
        cfg = self.cfg
        self.ds = ForesightDataset(cfg.data, aux_views=cfg.aux_views)
        self.rows: list[SampleRow] = list(self.ds.rows)
        if not self.rows:
            raise TrainError(f"dataset {str(cfg.data)!r} has no (input, target) pairs")
        self.aux_names = self.ds.aux_views
        prompts = sorted({r.prompt for r in self.rows})
        self.prompt = prompts[0] if len(prompts) == 1 else ""
        # Every image the autoencoder learns from: all views, inputs and targets.
        paths: dict[str, None] = {}
        for r in self.rows:
            for p in (r.input_path, r.target_path, *r.aux_input_paths.values()):
                paths[str(p)] = None
            for v in self.aux_names:
                paths[str(r.aux_target_paths[v])] = None
        self.image_paths = list(paths)
        self.image_index = {p: i for i, p in enumerate(self.image_paths)}
        k = min(self.cfg.validation_samples, len(self.rows))
        self.val_rows = (
            [
                self.rows[i]
                for i in sorted({round(x) for x in np.linspace(0, len(self.rows) - 1, k)})
            ]
            if k
            else []
        )

    def _build_model(self, resume_dir: Path | None) -> None:
        cfg = self.cfg
        n_aux = len(self.aux_names)
        if resume_dir is not None:
            self.pipe = self._load_model(resume_dir / "model")
        elif cfg.init is not None:
            self.pipe = self._load_model(Path(cfg.init))
            n_model = self.pipe.n_aux_views
            if n_aux < n_model:
                raise TrainError(
                    f"model {str(cfg.init)!r} takes {n_model} auxiliary view(s), the dataset "
                    f"gives {n_aux} ({list(self.aux_names)}); pass a dataset with them"
                )
            if n_aux > n_model:
                log.info("widening conv_in: %d -> %d aux views (new channels zero)", n_model, n_aux)
                widen_conv_in(self.pipe.unet, unet_in_channels(n_aux))
        else:
            from i2s_flight.foresight.models import build_pipeline

            self.pipe = build_pipeline(
                cfg.config,
                n_aux_views=n_aux,
                seed=cfg.seed,
                image_size=cfg.image_size,
                prompt=self.prompt,
            ).to(self.device)
        pipe = self.pipe
        factor = 2 ** (len(pipe.vae.config.block_out_channels) - 1)
        if cfg.image_size % factor:
            raise TrainError(
                f"TrainConfig.image_size: {cfg.image_size} is not a multiple of the VAE's "
                f"downsampling factor {factor}"
            )
        pipe.unet.register_to_config(sample_size=cfg.image_size // factor)
        pipe.i2s_info = replace(pipe.i2s_info, image_size=cfg.image_size, prompt=self.prompt)
        self.noise_scheduler = make_scheduler("ddpm", pipe.scheduler.config)
        for module in (pipe.text_encoder, pipe.vae, pipe.unet):
            module.requires_grad_(False)
        pipe.text_encoder.eval()
        pipe.unet.train()
        with torch.no_grad():
            self.empty_embeds = self._encode_prompt("")
            self.prompt_embeds = {p: self._encode_prompt(p) for p in {r.prompt for r in self.rows}}

    def _load_model(self, folder: Path) -> Any:
        with _no_library_progress_bars():
            return load_model(folder, device=str(self.device), dtype=torch.float32)

    def _encode_prompt(self, prompt: str) -> torch.Tensor:
        # The pipeline's own text encoding, so training and inference embed prompts alike.
        embeds: torch.Tensor = self.pipe._encode_prompt(prompt, self.device, 1, False)
        return embeds[0].float()

    def _make_optimizers(self) -> None:
        from diffusers.optimization import get_scheduler

        cfg = self.cfg
        pipe = self.pipe
        # One kernel per step on CUDA; multi-tensor on the CPU (the per-tensor loop costs
        # half as much again as a tiny model's backward pass).
        fused = self.device.type == "cuda"
        opt_kw: dict[str, Any] = {"fused": True} if fused else {"foreach": True}
        self.unet_params = list(pipe.unet.parameters())
        self.unet_opt = torch.optim.AdamW(
            self.unet_params,
            lr=cfg.lr,
            betas=cfg.adam_betas,
            eps=cfg.adam_eps,
            weight_decay=cfg.weight_decay,
            **opt_kw,
        )
        name = "constant_with_warmup" if cfg.lr_schedule == "constant" else "cosine"
        self.unet_sched = get_scheduler(
            name,
            self.unet_opt,
            num_warmup_steps=cfg.warmup_steps,
            num_training_steps=max(cfg.steps, 1),
        )
        self.vae_params = list(pipe.vae.parameters())
        self.vae_opt = torch.optim.AdamW(
            self.vae_params,
            lr=cfg.vae_lr,
            betas=cfg.adam_betas,
            eps=cfg.adam_eps,
            weight_decay=cfg.weight_decay,
            **opt_kw,
        )
        vae_warmup = min(cfg.warmup_steps, self.vae_steps // 10)
        self.vae_sched = get_scheduler(
            "constant_with_warmup", self.vae_opt, num_warmup_steps=vae_warmup
        )
        self.scaler = torch.amp.GradScaler("cuda", enabled=self.precision == "fp16")

    # ------------------------------------------------------------ data

    def _load(self, path: str | Path) -> np.ndarray:
        size = self.cfg.image_size
        return resize_rgb(read_png(path), size, size)

    def _indices(self, phase: str, micro: int, n: int, batch: int) -> list[int]:
        """Items ``micro * batch ..`` of an endless stream of per-epoch permutations of
        ``range(n)``, each seeded by ``(seed, phase, epoch)``: a pure function of the step."""
        out = []
        for pos in range(micro * batch, (micro + 1) * batch):
            epoch, k = divmod(pos, n)
            key = (phase, epoch)
            perm = self._perms.get(key)
            if perm is None:
                rng = np.random.default_rng([self.cfg.seed, PHASES.index(phase), epoch])
                perm = rng.permutation(n)
                self._perms = {key: perm}  # one epoch at a time is all a step needs
            out.append(int(perm[k]))
        return out

    def _generator(self, phase: str, micro: int) -> torch.Generator:
        return torch.Generator(device=self.device).manual_seed(
            _seed_for(self.cfg.seed, phase, micro)
        )

    def _autocast(self) -> contextlib.AbstractContextManager[Any]:
        if self.amp_dtype is None:
            return contextlib.nullcontext()
        return torch.autocast(device_type="cuda", dtype=self.amp_dtype)

    def _latent_params(self, paths: Sequence[str | Path]) -> torch.Tensor:
        """(B, 2 * latent, h, w): each image's latent distribution (mean, log variance) as
        the frozen VAE's encoder gives it. With ``cache_latents`` each image is encoded
        once, in fixed chunks of :data:`ENCODE_CHUNK` images in dataset order, so its
        numbers never depend on which step first asked for it (a resumed run gets the very
        same ones)."""
        keys = [str(p) for p in paths]
        if not self.cfg.cache_latents:
            return self._encode(keys)
        missing = dict.fromkeys(k for k in keys if k not in self.latents)
        for chunk in dict.fromkeys(self.image_index[k] // ENCODE_CHUNK for k in missing):
            names = self.image_paths[chunk * ENCODE_CHUNK : (chunk + 1) * ENCODE_CHUNK]
            self.latents.update(zip(names, self._encode(names), strict=True))
        return torch.stack([self.latents[k] for k in keys])

    def _encode(self, paths: Sequence[str]) -> torch.Tensor:
        with torch.no_grad(), self._autocast():
            x = _to_tensor([self._load(p) for p in paths], self.device)
            moments: torch.Tensor = self.pipe.vae.encode(x).latent_dist.parameters
        return moments.float()

    # ------------------------------------------------------------ losses

    def _unet_loss(self, rows: Sequence[SampleRow], gen: torch.Generator) -> torch.Tensor:
        from diffusers.models.autoencoders.vae import DiagonalGaussianDistribution

        pipe, q = self.pipe, self.cfg.conditioning_dropout
        b = len(rows)
        # 1. Target latents: a VAE sample of the target frame, scaled.
        target = DiagonalGaussianDistribution(self._latent_params([r.target_path for r in rows]))
        latents = target.sample(generator=gen) * pipe.vae.config.scaling_factor
        # 2. Condition: [main, aux_1..aux_N] latents, the mode, unscaled.
        views = [
            [r.input_path for r in rows],
            *([r.aux_input_paths[v] for r in rows] for v in self.aux_names),
        ]
        cond = torch.cat(
            [DiagonalGaussianDistribution(self._latent_params(v)).mode() for v in views], dim=1
        )
        # 3. Noise at t ~ U{0..T-1}.
        noise = torch.randn(latents.shape, generator=gen, device=self.device)
        n_t = int(self.noise_scheduler.config.num_train_timesteps)
        t = torch.randint(0, n_t, (b,), generator=gen, device=self.device)
        noisy = self.noise_scheduler.add_noise(latents, noise, t)
        # 4. Conditioning dropout: r < 2q drops the prompt, q <= r < 3q the image condition.
        r = torch.rand(b, generator=gen, device=self.device)
        embeds = torch.stack([self.prompt_embeds[row.prompt] for row in rows])
        drop_text = (r < 2 * q).view(b, 1, 1)
        embeds = torch.where(drop_text, self.empty_embeds.unsqueeze(0), embeds)
        keep_image = 1.0 - ((r >= q) & (r < 3 * q)).float()
        cond = cond * keep_image.view(b, 1, 1, 1)
        # 5. Predict the noise (or velocity).
        with self._autocast():
            pred = pipe.unet(
                torch.cat([noisy, cond], dim=1), t, encoder_hidden_states=embeds, return_dict=False
            )[0]
        kind = self.noise_scheduler.config.prediction_type
        if kind == "epsilon":
            goal = noise
        elif kind == "v_prediction":
            goal = self.noise_scheduler.get_velocity(latents, noise, t)
        else:
            raise TrainError(
                f"scheduler prediction_type {kind!r}: expected 'epsilon' or 'v_prediction'"
            )
        return F.mse_loss(pred.float(), goal.float())

    def _vae_loss(self, paths: Sequence[str], gen: torch.Generator) -> torch.Tensor:
        x = _to_tensor([self._load(p) for p in paths], self.device)
        from diffusers.models.autoencoders.vae import DiagonalGaussianDistribution

        vae = self.pipe.vae
        with self._autocast():
            moments = vae.encode(x).latent_dist.parameters
        # The KL sums over every latent element: in float32 (float16 overflows at 256 px).
        posterior = DiagonalGaussianDistribution(moments.float())
        with self._autocast():
            recon = vae.decode(posterior.sample(generator=gen), return_dict=False)[0]
        rec = F.l1_loss(recon.float(), x)
        kl = posterior.kl().mean() / float(x[0].numel())
        return rec + self.cfg.kl_weight * kl

    # ------------------------------------------------------------ steps

    def _optimizer_step(
        self,
        phase: str,
        step: int,
        accum: int,
        micro_loss: Callable[[int, torch.Generator], torch.Tensor],
        params: list[torch.nn.Parameter],
        opt: torch.optim.Optimizer,
        sched: Any,
    ) -> dict[str, Any]:
        opt.zero_grad(set_to_none=True)
        total = torch.zeros((), device=self.device)
        for micro in range(accum):
            m = step * accum + micro
            loss = micro_loss(m, self._generator(phase, m))
            self.scaler.scale(loss / accum).backward()
            total += loss.detach()
        self.scaler.unscale_(opt)
        grad_norm = (
            torch.nn.utils.clip_grad_norm_(params, self.cfg.max_grad_norm)
            if self.cfg.max_grad_norm > 0
            else torch.tensor(math.nan)
        )
        lr = float(sched.get_last_lr()[0])
        self.scaler.step(opt)
        self.scaler.update()
        sched.step()
        return {
            "phase": phase,
            "step": step + 1,
            "loss": float(total) / accum,
            "lr": lr,
            "grad_norm": float(grad_norm),
            "time_s": round(self._elapsed(), 4),
        }

    def _unet_micro(self, m: int, gen: torch.Generator) -> torch.Tensor:
        idx = self._indices("unet", m, len(self.rows), self.cfg.batch_size)
        return self._unet_loss([self.rows[i] for i in idx], gen)

    def _vae_micro(self, m: int, gen: torch.Generator) -> torch.Tensor:
        idx = self._indices("vae", m, len(self.image_paths), self.vae_batch)
        return self._vae_loss([self.image_paths[i] for i in idx], gen)

    def _calibrate_vae(self) -> None:
        """Set the VAE's ``scaling_factor`` to 1 / std of its latents on the data (up to 64
        images), then freeze it; the latent cache starts here."""
        from diffusers.models.autoencoders.vae import DiagonalGaussianDistribution

        vae = self.pipe.vae
        vae.eval()
        if self.vae_steps > 0:
            k = min(64, len(self.image_paths))
            gen = self._generator("calibrate", 0)
            samples = []
            with torch.no_grad():
                for i in range(0, k, self.vae_batch):
                    chunk = self.image_paths[i : min(k, i + self.vae_batch)]
                    with self._autocast():
                        moments = vae.encode(
                            _to_tensor([self._load(p) for p in chunk], self.device)
                        ).latent_dist.parameters
                    dist = DiagonalGaussianDistribution(moments.float())
                    samples.append(dist.sample(generator=gen))
            std = float(torch.cat(samples).std())
            scaling = 1.0 / max(std, 1e-6)
            vae.register_to_config(scaling_factor=scaling)
            self._record(
                {
                    "phase": "calibration",
                    "event": "scaling_factor",
                    "scaling_factor": scaling,
                    "latent_std": std,
                    "step": self.vae_step,
                }
            )
            self._save_reconstructions()
        self.vae_calibrated = True
        self.latents.clear()

    # ------------------------------------------------------------ validation

    def _save_reconstructions(self) -> None:
        if not self.val_rows:
            return
        paths = [str(r.input_path) for r in self.val_rows]
        x = _to_tensor([self._load(p) for p in paths], self.device)
        with torch.no_grad(), self._autocast():
            z = self.pipe.vae.encode(x).latent_dist.mode()
            recon = self.pipe.vae.decode(z, return_dict=False)[0]
        grid = _grid([[a, b] for a, b in zip(_to_uint8(x), _to_uint8(recon), strict=True)])
        d = self.out / "validation"
        d.mkdir(parents=True, exist_ok=True)
        _write_atomic_bytes(d / f"{checkpoint_name('vae', self.vae_step)}.png", encode_png(grid))

    def _validate(self) -> dict[str, Any]:
        """Subgoals for the validation pairs; grid PNG and the photometric errors."""
        from i2s_flight.servo.photometric import photometric_error

        pipe = self.pipe
        pipe.unet.eval()
        rows_out, pe_gen, pe_input = [], [], []
        try:
            for k, row in enumerate(self.val_rows):
                main = self._load(row.input_path)
                aux = [self._load(row.aux_input_paths[v]) for v in self.aux_names]
                target = self._load(row.target_path)
                gen = torch.Generator(device=self.device).manual_seed(self.cfg.seed + k)
                with torch.no_grad(), self._autocast():
                    out = pipe(
                        row.prompt,
                        image=main.astype(np.float32) / 255.0,
                        aux_images=[a.astype(np.float32) / 255.0 for a in aux],
                        num_inference_steps=self.cfg.validation_inference_steps,
                        guidance_scale=VALIDATION_TEXT_GUIDANCE,
                        image_guidance_scale=VALIDATION_IMAGE_GUIDANCE,
                        generator=gen,
                        output_type="np",
                    )
                img = np.asarray(out.images[0], dtype=np.float32)
                generated = (np.clip(img, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
                rows_out.append([main, *aux, target, generated])
                pe_gen.append(photometric_error(generated, target))
                pe_input.append(photometric_error(main, target))
        finally:
            pipe.unet.train()
        d = self.out / "validation"
        d.mkdir(parents=True, exist_ok=True)
        path = d / f"{checkpoint_name('unet', self.step)}.png"
        _write_atomic_bytes(path, encode_png(_grid(rows_out)))
        return {
            "phase": "validation",
            "step": self.step,
            "pe_generated": float(np.mean(pe_gen)),
            "pe_input": float(np.mean(pe_input)),
            "image": str(path.relative_to(self.out)),
            "time_s": round(self._elapsed(), 4),
        }

    # ------------------------------------------------------------ checkpoints

    def _state(self) -> dict[str, Any]:
        return {
            "version": STATE_VERSION,
            "step": self.step,
            "vae_step": self.vae_step,
            "vae_calibrated": self.vae_calibrated,
            "elapsed_s": self._elapsed(),
            "unet_opt": self.unet_opt.state_dict(),
            "unet_sched": self.unet_sched.state_dict(),
            "vae_opt": self.vae_opt.state_dict() if not self.vae_calibrated else None,
            "vae_sched": self.vae_sched.state_dict(),
            "scaler": self.scaler.state_dict(),
            "config": json.dumps(self.cfg.to_json()),
        }

    def _save_checkpoint(self) -> Path:
        phase = "unet" if self.vae_calibrated else "vae"
        step = self.step if phase == "unet" else self.vae_step
        root = self.out / CHECKPOINTS
        final = root / checkpoint_name(phase, step)
        if (final / STATE_FILE).is_file():
            return final
        tmp = root / f".partial-{final.name}-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        _save(self.pipe, tmp / "model")
        torch.save(self._state(), tmp / STATE_FILE)
        shutil.rmtree(final, ignore_errors=True)
        os.replace(tmp, final)
        keep = self.cfg.keep_checkpoints
        for old in list_checkpoints(self.out)[: -keep if keep else None]:
            if old != final:
                shutil.rmtree(old, ignore_errors=True)
        return final

    def _check_resumable(self, ckpt: Path, saved: dict[str, Any]) -> None:
        now = self.cfg.to_json()
        fixed = list(_CURVE_FIELDS) + (["steps"] if self.cfg.lr_schedule == "cosine" else [])
        diffs = [
            f"{k}: checkpoint {saved.get(k)!r}, now {now.get(k)!r}"
            for k in fixed
            if saved.get(k) != now.get(k)
        ]
        if diffs:
            raise TrainError(
                f"cannot resume from {str(ckpt)!r}: the run that wrote it differs in "
                + "; ".join(diffs)
                + " (these shape the loss curve; use another --out to train anew)"
            )

    def _restore(self, ckpt: Path) -> None:
        state = torch.load(ckpt / STATE_FILE, map_location=self.device, weights_only=True)
        if state.get("version") != STATE_VERSION:
            raise TrainError(
                f"{str(ckpt / STATE_FILE)!r}: version {state.get('version')!r}, this code reads {STATE_VERSION}"
            )
        self._check_resumable(ckpt, json.loads(state["config"]))
        self.step, self.vae_step = int(state["step"]), int(state["vae_step"])
        self.vae_calibrated = bool(state["vae_calibrated"])
        self.elapsed_before = float(state["elapsed_s"])
        self.unet_opt.load_state_dict(state["unet_opt"])
        self.unet_sched.load_state_dict(state["unet_sched"])
        if state["vae_opt"] is not None:
            self.vae_opt.load_state_dict(state["vae_opt"])
        self.vae_sched.load_state_dict(state["vae_sched"])
        self.scaler.load_state_dict(state["scaler"])
        if self.vae_calibrated:
            self.pipe.vae.eval()
        # The loss log goes on from the checkpoint: later records (from a run that went on
        # past it and was lost) are dropped.
        order = {"vae": 0, "calibration": 1, "unet": 2, "validation": 2}
        here = (2, self.step) if self.vae_calibrated else (0, self.vae_step)
        kept = [
            r
            for r in read_loss_log(self.out)
            if (order.get(r.get("phase", ""), 2), int(r.get("step", 0))) <= here
        ]
        text = "".join(json.dumps(r) + "\n" for r in kept)
        _write_atomic_bytes(self.out / LOSS_JSONL, text.encode("utf-8"))

    # ------------------------------------------------------------ bookkeeping

    def _elapsed(self) -> float:
        return self.elapsed_before + time.perf_counter() - self.t0

    def _record(self, rec: dict[str, Any]) -> None:
        self.history.append(rec)
        with open(self.out / LOSS_JSONL, "a", encoding="utf-8") as f:
            f.write(json.dumps(rec) + "\n")

    def _check_loss(self, rec: dict[str, Any]) -> None:
        """Raise after 10 non-finite losses in a row (one now and then is fp16 overflow,
        which the grad scaler skips)."""
        self._bad_losses = 0 if math.isfinite(rec["loss"]) else self._bad_losses + 1
        if self._bad_losses >= 10:
            raise TrainError(
                f"loss is {rec['loss']} for {self._bad_losses} steps in a row at "
                f"{rec['phase']} step {rec['step']}; lower the learning rate (lr "
                f"{self.cfg.lr}, vae_lr {self.cfg.vae_lr})"
            )

    def _out_of_time(self, started: float) -> bool:
        m = self.cfg.max_minutes
        return m is not None and time.perf_counter() - started >= 60.0 * m

    # ------------------------------------------------------------ the run

    def run(self) -> TrainReport:
        cfg = self.cfg
        started = time.perf_counter()
        # 1. The output folder: resume, or refuse to mix a new run into an old one.
        self.out.mkdir(parents=True, exist_ok=True)
        ckpt = latest_checkpoint(self.out) if cfg.resume else None
        if not cfg.resume and (list_checkpoints(self.out) or (self.out / LOSS_JSONL).exists()):
            raise TrainError(
                f"{str(self.out)!r} holds a training run already (checkpoints or {LOSS_JSONL}); "
                "pass resume=True (--resume) to go on, or another out folder"
            )
        if cfg.resume and ckpt is None:
            log.info("no checkpoint in %s: starting afresh", self.out)
            (self.out / LOSS_JSONL).unlink(missing_ok=True)
        if self.device.type == "cuda":
            torch.backends.cuda.matmul.allow_tf32 = True
            torch.backends.cudnn.allow_tf32 = True
        # 2. Data, model, optimisers (and their saved state).
        self._open_data()
        self._build_model(ckpt)
        self._make_optimizers()
        if ckpt is not None:
            self._restore(ckpt)
            log.info("resuming from %s (vae step %d, unet step %d)", ckpt, self.vae_step, self.step)
        (self.out / CONFIG_JSON).write_text(
            json.dumps(cfg.to_json(), indent=1) + "\n", encoding="utf-8"
        )
        stopped = "done"
        with _Progress(cfg.progress) as bar:
            # 3. VAE phase (models from scratch).
            if not self.vae_calibrated and self.vae_step < self.vae_steps:
                self.pipe.vae.requires_grad_(True)
                self.pipe.vae.train()
                bar.start("vae", self.vae_steps, self.vae_step)
                while self.vae_step < self.vae_steps:
                    rec = self._optimizer_step(
                        "vae",
                        self.vae_step,
                        1,
                        self._vae_micro,
                        self.vae_params,
                        self.vae_opt,
                        self.vae_sched,
                    )
                    self.vae_step += 1
                    self._check_loss(rec)
                    self._record(rec)
                    bar.advance(rec)
                    if cfg.checkpoint_every and self.vae_step % cfg.checkpoint_every == 0:
                        self._save_checkpoint()
                    if self._out_of_time(started):
                        stopped = "time budget"
                        break
                self.pipe.vae.requires_grad_(False)
            if stopped == "done" and not self.vae_calibrated:
                self._calibrate_vae()
            # 4. UNet phase.
            if stopped == "done":
                self.pipe.unet.requires_grad_(True)
                bar.start("unet", cfg.steps, self.step)
                while self.step < cfg.steps:
                    rec = self._optimizer_step(
                        "unet",
                        self.step,
                        cfg.grad_accum,
                        self._unet_micro,
                        self.unet_params,
                        self.unet_opt,
                        self.unet_sched,
                    )
                    self.step += 1
                    self._check_loss(rec)
                    self._record(rec)
                    bar.advance(rec)
                    if cfg.validate_every and self.step % cfg.validate_every == 0 and self.val_rows:
                        self._record(self._validate())
                    if cfg.checkpoint_every and self.step % cfg.checkpoint_every == 0:
                        self._save_checkpoint()
                    if self._out_of_time(started):
                        stopped = "time budget"
                        break
                validated = any(
                    r["phase"] == "validation" and r["step"] == self.step for r in self.history
                )
                if cfg.validate_every and self.val_rows and self.step > 0 and not validated:
                    self._record(self._validate())
        # 5. The last checkpoint (to resume or extend) and the final model.
        self._save_checkpoint()
        model_dir = self.out / "model"
        info = self.pipe.i2s_info
        extra = dict(info.extra)
        extra["training"] = {
            "data": str(Path(cfg.data).resolve()),
            # The dataset's n (frames per sequence) and identity: the n ablation
            # (evaluation/ablation.py) groups models by it.
            "frames_per_episode": self.ds.manifest.frames_per_episode,
            "data_fingerprint": self.ds.manifest.fingerprint,
            "steps": self.step,
            "vae_steps": self.vae_step,
            "image_size": cfg.image_size,
            "aux_views": list(self.aux_names),
            "last_loss": next(
                (r["loss"] for r in reversed(read_loss_log(self.out)) if r.get("phase") == "unet"),
                None,
            ),
        }
        self.pipe.i2s_info = replace(info, extra=extra)
        tmp = self.out / f".partial-model-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        _save(self.pipe, tmp)
        shutil.rmtree(model_dir, ignore_errors=True)
        os.replace(tmp, model_dir)
        return TrainReport(
            out=self.out,
            model_dir=model_dir,
            step=self.step,
            vae_step=self.vae_step,
            stopped=stopped,
            seconds=time.perf_counter() - started,
            history=self.history,
            resumed_from=ckpt,
            precision=self.precision,
            device=str(self.device),
        )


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


def train_foresight(config: TrainConfig) -> TrainReport:
    """Train (or fine-tune, or resume) an ``ip2p`` foresight model: see the module
    docstring. Returns a :class:`TrainReport`; the final model is ``report.model_dir``."""
    return _Trainer(config).run()
