"""Training the Pose-Diffusion policy on a dataset folder's demonstrations (docs/foresight.md,
"The Pose-Diffusion baseline"). Small enough for a CPU.

``train_policy(PolicyTrainConfig(data=DIR, out=OUT, ...))`` (or ``i2s-flight train-policy``):

1. **Demonstrations.** Every frame of every episode (main view, resized to ``size``) with
   its action from the episode's camera poses (``info.T_ned_cam``, :func:`episode_actions`;
   the last frame's is zero). All of it is held in memory as uint8 (400 x 9 frames at 64 px:
   44 MB). The action normalisation (per entry: min and max over the data) goes into the
   model's config.
2. **Steps.** A batch drawn from a per-epoch permutation, brightness/contrast jitter
   (``augment``), the DDPM noise-prediction loss, AdamW with a linear warm-up then cosine
   decay, gradient-norm clipping. Every draw comes from one ``torch.Generator`` seeded with
   ``seed`` and the model is initialised from ``seed``: the same config on the same
   machine and thread count gives the same loss curve.
3. **Validation** (``val_data``, every ``val_every`` steps): DDIM samples for a fixed set
   of frames against the expert's actions: the mean translation error (m) and rotation
   error (deg) of the first action, next to what always predicting the mean training
   action would score.
4. **Outputs.** ``OUT/loss.jsonl`` (a line per step: ``kind: "train"``, and per validation:
   ``kind: "val"``), ``OUT/model/`` (:meth:`PoseDiffusionPolicy.save`; written every
   ``checkpoint_every`` steps and at the end; the EMA of the weights, ``ema_decay``),
   ``OUT/train_config.json``. ``max_minutes``
   stops early, saving the model.
"""

from __future__ import annotations

import copy
import json
import math
import sys
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from i2s_flight.datasets.format import ForesightDataset
from i2s_flight.policy.actions import ACTION_SPACES, camera_motion, episode_actions
from i2s_flight.policy.pose_diffusion import (
    POLICY_PRESETS,
    PolicyConfig,
    PoseDiffusionPolicy,
    images_to_tensor,
)

LOSS_JSONL = "loss.jsonl"
MODEL_DIR = "model"
#: Episode ``info`` keys that hold the camera pose of every frame (door: NED).
POSE_KEYS = ("T_ned_cam", "T_base_cam")


class TrainError(ValueError):
    """Bad training arguments or data; the message names the field or the file."""


@dataclass
class PolicyTrainConfig:
    data: Path
    out: Path
    steps: int = 20_000
    batch_size: int = 64
    lr: float = 3e-4
    weight_decay: float = 1e-6
    warmup_steps: int = 200
    size: int = 64
    model: str = "small"  # a POLICY_PRESETS name
    horizon: int = 1
    action_space: str = "camera4"
    augment: bool = True
    seed: int = 0
    max_minutes: float | None = None
    checkpoint_every: int = 2000  # 0: only at the end
    val_data: Path | None = None
    val_every: int = 1000
    val_frames: int = 256
    sample_steps: int = 10
    ema_decay: float = 0.999  # the saved and validated weights: an EMA (0: the raw ones)
    progress: bool = True

    def __post_init__(self) -> None:
        self.data, self.out = Path(self.data), Path(self.out)
        self.val_data = Path(self.val_data) if self.val_data is not None else None
        checks = [
            ("steps", self.steps >= 1, ">= 1"),
            ("batch_size", self.batch_size >= 1, ">= 1"),
            ("lr", math.isfinite(self.lr) and self.lr > 0, "a finite number > 0"),
            ("weight_decay", self.weight_decay >= 0, ">= 0"),
            ("warmup_steps", self.warmup_steps >= 0, ">= 0"),
            ("size", 16 <= self.size <= 512, "16..512 px"),
            ("model", self.model in POLICY_PRESETS, f"one of {list(POLICY_PRESETS)}"),
            ("horizon", 1 <= self.horizon <= 16, "1..16"),
            ("action_space", self.action_space in ACTION_SPACES, f"one of {list(ACTION_SPACES)}"),
            ("max_minutes", self.max_minutes is None or self.max_minutes > 0, "minutes > 0"),
            ("checkpoint_every", self.checkpoint_every >= 0, ">= 0"),
            ("val_every", self.val_every >= 1, ">= 1"),
            ("val_frames", self.val_frames >= 1, ">= 1"),
            ("sample_steps", self.sample_steps >= 1, ">= 1"),
            ("ema_decay", 0 <= self.ema_decay < 1, "0 <= decay < 1"),
        ]
        for name, ok, expected in checks:
            if not ok:
                raise TrainError(f"{name}: expected {expected}, got {getattr(self, name)!r}")

    def to_json(self) -> dict[str, Any]:
        return {k: str(v) if isinstance(v, Path) else v for k, v in asdict(self).items()}


@dataclass
class Demonstrations:
    """Frames (N, 3, S, S) uint8 and their actions (N, horizon, D) float32."""

    images: torch.Tensor
    actions: torch.Tensor
    episodes: int


@dataclass
class PolicyTrainReport:
    out: Path
    model_dir: Path
    steps: int
    seconds: float
    stopped: str  # "steps done" or "max_minutes reached"
    losses: list[float] = field(default_factory=list)
    validations: list[dict[str, Any]] = field(default_factory=list)


def load_demonstrations(
    data: Path, size: int, action_space: str, horizon: int, max_frames: int | None = None
) -> Demonstrations:
    """Every frame of a dataset folder with its expert action (module docstring, step 1)."""
    ds = ForesightDataset(data, size=size, aux_views=())
    images: list[np.ndarray] = []
    actions: list[np.ndarray] = []
    for ep in range(ds.manifest.episodes):
        info = ds.episode_info(ep).get("info") or {}
        key = next((k for k in POSE_KEYS if k in info), None)
        where = f"{ds.root}/episodes/{ep:06d}/episode.json"
        if key is None:
            raise TrainError(f"{where}: info has no camera poses (one of {list(POSE_KEYS)})")
        poses = np.asarray(info[key], dtype=np.float64)
        if poses.shape != (ds.manifest.frames_per_episode, 4, 4):
            raise TrainError(
                f"{where}: info.{key}: expected {ds.manifest.frames_per_episode} 4x4 poses, "
                f"got shape {poses.shape}"
            )
        images += ds.frames(ep)
        actions.append(episode_actions(poses, action_space, horizon))
        if max_frames is not None and len(images) >= max_frames:
            break
    n = len(images) if max_frames is None else min(len(images), max_frames)
    acts = torch.from_numpy(np.concatenate(actions)[:n]).float()
    return Demonstrations(images_to_tensor(images[:n], size), acts, ds.manifest.episodes)


def read_loss_log(out: str | Path) -> list[dict[str, Any]]:
    path = Path(out) / LOSS_JSONL
    return [json.loads(line) for line in path.read_text(encoding="utf-8").splitlines() if line]


def _augment(images_u8: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
    """Brightness and contrast jitter (the worlds' light varies); no shifts: a shifted
    image would mean another yaw, and the action would no longer match it."""
    b = images_u8.shape[0]
    x = images_u8.float()
    contrast = 0.8 + 0.4 * torch.rand((b, 1, 1, 1), generator=gen)
    brightness = 25.0 * (2 * torch.rand((b, 1, 1, 1), generator=gen) - 1)
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    return ((x - mean) * contrast + mean + brightness).clamp(0, 255).round().to(torch.uint8)


def _ema_update(ema: torch.nn.Module, model: torch.nn.Module, decay: float, step: int) -> None:
    """Exponential moving average of the weights, its decay warmed up (early weights are
    noise; Diffusion Policy samples from an EMA too)."""
    d = min(decay, (1 + step) / (10 + step))
    with torch.no_grad():
        for e, p in zip(ema.parameters(), model.parameters(), strict=True):
            e.lerp_(p, 1.0 - d)


def _lr_at(cfg: PolicyTrainConfig, step: int) -> float:
    if step < cfg.warmup_steps:
        return cfg.lr * (step + 1) / cfg.warmup_steps
    done = (step - cfg.warmup_steps) / max(1, cfg.steps - cfg.warmup_steps)
    return cfg.lr * 0.5 * (1 + math.cos(math.pi * min(1.0, done)))


def action_errors(
    policy: PoseDiffusionPolicy, demos: Demonstrations, steps: int, seed: int
) -> dict[str, float]:
    """Mean translation (m) and rotation (deg) error of sampled first actions, and of the
    data's mean action (the floor a policy that ignores the image gets)."""
    space = policy.config.action_space
    gen = torch.Generator().manual_seed(seed)
    policy.eval()
    try:
        pred = policy.sample(demos.images, steps, gen)[:, 0].double().numpy()
    finally:
        policy.train()
    true = demos.actions[:, 0].double().numpy()
    mean = np.broadcast_to(true.mean(axis=0), true.shape)

    def errs(a: np.ndarray) -> tuple[float, float]:
        m = np.stack([camera_motion(x, space) for x in a]) - np.stack(
            [camera_motion(x, space) for x in true]
        )
        t = float(np.linalg.norm(m[:, :3], axis=1).mean())
        return t, float(np.degrees(np.linalg.norm(m[:, 3:], axis=1).mean()))

    (t, r), (t0, r0) = errs(pred), errs(mean)
    return {
        "translation_error_m": t,
        "rotation_error_deg": r,
        "mean_action_translation_error_m": t0,
        "mean_action_rotation_error_deg": r0,
    }


def train_policy(
    cfg: PolicyTrainConfig, log: Callable[[str], None] | None = None
) -> PolicyTrainReport:
    """Train a Pose-Diffusion policy (module docstring); returns what happened."""
    say = log or (lambda s: print(s, file=sys.stderr, flush=True))
    t_start = time.monotonic()
    # 1. Demonstrations and the model, its action normalisation from the data.
    demos = load_demonstrations(cfg.data, cfg.size, cfg.action_space, cfg.horizon)
    val = (
        load_demonstrations(cfg.val_data, cfg.size, cfg.action_space, cfg.horizon, cfg.val_frames)
        if cfg.val_data is not None
        else None
    )
    flat = demos.actions.reshape(len(demos.actions), -1)
    pconfig = PolicyConfig(
        image_size=cfg.size,
        action_space=cfg.action_space,
        horizon=cfg.horizon,
        action_low=tuple(flat.min(0).values.tolist()),
        action_high=tuple(flat.max(0).values.tolist()),
        extra={"data": str(cfg.data), "preset": cfg.model},
        **POLICY_PRESETS[cfg.model],
    )
    policy = PoseDiffusionPolicy(pconfig, seed=cfg.seed)
    ema = copy.deepcopy(policy).requires_grad_(False)
    policy.train()
    n_params = sum(p.numel() for p in policy.parameters())
    say(
        f"train-policy: {len(demos.images)} frames of {demos.episodes} episodes at {cfg.size} px, "
        f"{cfg.action_space} x {cfg.horizon}, {cfg.model} model ({n_params / 1e6:.2f} M params), "
        f"{torch.get_num_threads()} torch thread(s)"
    )
    cfg.out.mkdir(parents=True, exist_ok=True)
    (cfg.out / "train_config.json").write_text(json.dumps(cfg.to_json(), indent=1) + "\n")
    opt = torch.optim.AdamW(policy.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    gen = torch.Generator().manual_seed(cfg.seed)
    order = torch.randperm(len(demos.images), generator=gen)
    cursor = 0
    losses: list[float] = []
    validations: list[dict[str, Any]] = []
    stopped, last_say = "steps done", time.monotonic()
    model_dir = cfg.out / MODEL_DIR

    def save(step: int) -> None:
        extra = {**pconfig.extra, "steps": step, "last_loss": losses[-1] if losses else None}
        ema.config = replace(pconfig, extra=extra)
        ema.save(model_dir)

    step = 0
    with open(cfg.out / LOSS_JSONL, "w", encoding="utf-8") as log_file:

        def record(rec: dict[str, Any]) -> None:
            log_file.write(json.dumps(rec) + "\n")
            log_file.flush()

        # 2. Steps.
        for step in range(1, cfg.steps + 1):
            if cursor + cfg.batch_size > len(order):
                order, cursor = torch.randperm(len(demos.images), generator=gen), 0
            idx = order[cursor : cursor + cfg.batch_size]
            cursor += cfg.batch_size
            images = demos.images[idx]
            if cfg.augment:
                images = _augment(images, gen)
            lr = _lr_at(cfg, step - 1)
            for group in opt.param_groups:
                group["lr"] = lr
            loss = policy.loss(images, demos.actions[idx], gen)
            if not torch.isfinite(loss):
                raise TrainError(f"the loss became {loss.item()} at step {step}")
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
            opt.step()
            _ema_update(ema, policy, cfg.ema_decay, step)
            losses.append(float(loss.item()))
            elapsed = time.monotonic() - t_start
            record({"kind": "train", "step": step, "loss": losses[-1], "lr": lr, "t_s": elapsed})
            # 3. Validation, checkpoints, progress, the time limit.
            if val is not None and (step % cfg.val_every == 0 or step == cfg.steps):
                errs = action_errors(ema, val, cfg.sample_steps, cfg.seed)
                validations.append({"step": step, **errs})
                record({"kind": "val", "step": step, "t_s": elapsed, **errs})
            if cfg.checkpoint_every and step % cfg.checkpoint_every == 0:
                save(step)
            out_of_time = cfg.max_minutes is not None and elapsed > 60 * cfg.max_minutes
            if cfg.progress and (time.monotonic() - last_say > 10 or step == cfg.steps):
                last_say = time.monotonic()
                recent = np.mean(losses[-100:])
                v = (
                    f", val translation {validations[-1]['translation_error_m']:.3f} m"
                    if validations
                    else ""
                )
                say(
                    f"step {step}/{cfg.steps} loss {recent:.4f} (last 100) lr {lr:.2e}{v}, "
                    f"{step / elapsed:.1f} step/s, {elapsed / 60:.1f} min"
                )
            if out_of_time:
                stopped = f"max_minutes reached ({cfg.max_minutes:g})"
                break
    # 4. The model at the end.
    if val is not None and (not validations or validations[-1]["step"] != step):
        validations.append({"step": step, **action_errors(ema, val, cfg.sample_steps, cfg.seed)})
        with open(cfg.out / LOSS_JSONL, "a", encoding="utf-8") as f:
            f.write(json.dumps({"kind": "val", "step": step, **validations[-1]}) + "\n")
    save(step)
    seconds = time.monotonic() - t_start
    say(f"train-policy: {step} steps, {stopped}, {seconds:.0f} s; model: {model_dir}")
    return PolicyTrainReport(cfg.out, model_dir, step, seconds, stopped, losses, validations)
