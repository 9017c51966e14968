"""Train the ``warp`` editor on a door-poses dataset: ``i2s-flight train-foresight --kind warp``.

Regression of the six standardised numbers (Huber loss) with AdamW and a cosine
learning rate, on CPU by default. Each batch is augmented: left-right mirroring (the
numbers change sign as :func:`~i2s_flight.foresight.warp_geometry.mirror` says),
brightness, contrast and colour gains, pixel noise. Resumable: ``OUT/checkpoint.pt``
every ``checkpoint_every`` steps; rerun the same command to go on. At the end,
``OUT/model/`` holds the model and :func:`evaluate_warp` measures it on the held-out
set: the photometric error of its subgoals to the oracle's subgoal (the view at the
target pose) against three references on the same pairs: copying the view, a fixed 1.15x
zoom, and the warp with the true numbers (what a perfect editor of this kind reaches).
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from i2s_flight.datasets.poses import load_door_poses
from i2s_flight.foresight.warp_geometry import WarpParams, mirror, warp_view
from i2s_flight.foresight.warp_model import WarpNet, WarpNetConfig, save_warp_model


@dataclass(frozen=True)
class WarpTrainConfig:
    steps: int = 4000
    batch_size: int = 64
    lr: float = 2e-3
    weight_decay: float = 1e-4
    max_minutes: float | None = None
    seed: int = 0
    threads: int = 2
    checkpoint_every: int = 500
    channels: tuple[int, ...] = (16, 32, 64, 128)
    hidden: int = 256


def _augment(
    x: torch.Tensor, y: np.ndarray, rng: np.random.Generator
) -> tuple[torch.Tensor, np.ndarray]:
    n = x.shape[0]
    flip = rng.uniform(size=n) < 0.5
    if flip.any():
        idx = torch.from_numpy(np.nonzero(flip)[0])
        x[idx] = torch.flip(x[idx], dims=[3])
        y[flip] = mirror(y[flip])
    gain = torch.from_numpy(rng.uniform(0.75, 1.25, size=(n, 1, 1, 1)).astype(np.float32))
    tint = torch.from_numpy(rng.uniform(0.9, 1.1, size=(n, 3, 1, 1)).astype(np.float32))
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    contrast = torch.from_numpy(rng.uniform(0.8, 1.2, size=(n, 1, 1, 1)).astype(np.float32))
    x = ((x - mean) * contrast + mean) * gain * tint
    x = x + 0.02 * torch.randn_like(x)
    return x.clamp(0.0, 1.0), y


def _to_tensor(images: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(images).permute(0, 3, 1, 2).float() / 255.0


def train_warp(
    data: Path,
    out: Path,
    config: WarpTrainConfig,
    val: Path | None = None,
    progress: Callable[[str], None] = print,
) -> dict[str, Any]:
    torch.set_num_threads(config.threads)
    ds = load_door_poses(data)
    manifest: dict[str, Any] = ds["manifest"]  # type: ignore[assignment]
    if manifest["split"] != "train":
        raise ValueError(f"{data}: an {manifest['split']!r} set; train on seeds < 1,000,000")
    images, targets = ds["images"], ds["targets"].astype(np.float64)
    mean, std = targets.mean(0), targets.std(0) + 1e-6
    # Mirroring keeps the mean of the sign-changing numbers at 0: standardise around 0.
    for k in (0, 3, 4):
        mean[k] = 0.0
    net_cfg = WarpNetConfig(
        size=int(images.shape[1]),
        channels=tuple(config.channels),
        hidden=config.hidden,
        target_mean=tuple(float(v) for v in mean),
        target_std=tuple(float(v) for v in std),
        spacing_m=float(manifest["spacing_m"]),
    )
    torch.manual_seed(config.seed)
    model = WarpNet(net_cfg)
    prompt0 = torch.zeros(config.batch_size, dtype=torch.long)
    x_all = _to_tensor(images)
    y_norm = lambda y: torch.from_numpy(((y - mean) / std).astype(np.float32))  # noqa: E731

    def batch_loss(rng: np.random.Generator) -> torch.Tensor:
        idx = rng.integers(0, len(images), size=config.batch_size)
        x, y = _augment(x_all[idx].clone(), targets[idx].copy(), rng)
        return torch.nn.functional.smooth_l1_loss(model(x, prompt0), y_norm(y), beta=0.5)

    evaluate = None if val is None else lambda: evaluate_warp(model, val)
    return fit(model, batch_loss, config, data, manifest, out, evaluate, progress)


def fit(
    model: WarpNet,
    batch_loss: Callable[[np.random.Generator], torch.Tensor],
    config: Any,
    data: Path,
    manifest: dict[str, Any],
    out: Path,
    evaluate: Callable[[], dict[str, Any]] | None,
    progress: Callable[[str], None],
) -> dict[str, Any]:
    """The warp editors' training loop (door and reach): AdamW with a cosine learning
    rate over ``config.steps`` steps of ``batch_loss(rng)``, resumable from
    ``OUT/checkpoint.pt``, a loss log, then the model and report in ``OUT``.
    ``config``: a dataclass with the fields of :class:`WarpTrainConfig`'s loop (steps,
    lr, weight_decay, max_minutes, seed, threads, checkpoint_every); ``evaluate``: the
    held-out figures, or None."""
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    out.mkdir(parents=True, exist_ok=True)
    ckpt_path = out / "checkpoint.pt"
    step, spent_s = 0, 0.0
    if ckpt_path.exists():
        ckpt = torch.load(ckpt_path, weights_only=False)
        if ckpt["train_config"] != asdict(config) or ckpt["data"] != str(data):
            raise ValueError(f"{out}: a checkpoint of another run is here; use a new --out")
        model.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["opt"])
        step, spent_s = int(ckpt["step"]), float(ckpt["spent_s"])
        progress(f"resuming at step {step} ({spent_s / 60:.1f} min spent)")
    rng = np.random.default_rng([config.seed, step])
    with open(out / "loss.jsonl", "a", encoding="utf-8") as loss_log:
        t0, last_print = time.monotonic() - spent_s, 0.0
        budget_s = None if config.max_minutes is None else config.max_minutes * 60.0
        model.train()
        stopped = "steps"
        while step < config.steps:
            lr = config.lr * 0.5 * (1 + math.cos(math.pi * step / config.steps))
            for g in opt.param_groups:
                g["lr"] = lr
            loss = batch_loss(rng)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            elapsed = time.monotonic() - t0
            loss_value = float(loss.detach())
            loss_log.write(
                json.dumps({"step": step, "loss": loss_value, "lr": lr, "t_s": round(elapsed, 2)})
                + "\n"
            )
            if elapsed - last_print > 30 or step == config.steps:
                last_print = elapsed
                progress(
                    f"step {step}/{config.steps}  loss {loss_value:.4f}  lr {lr:.2e}  {elapsed / 60:.1f} min"
                )
            if step % config.checkpoint_every == 0:
                loss_log.flush()
                torch.save(
                    {
                        "model": model.state_dict(),
                        "opt": opt.state_dict(),
                        "step": step,
                        "spent_s": elapsed,
                        "train_config": asdict(config),
                        "data": str(data),
                    },
                    ckpt_path,
                )
            if budget_s is not None and elapsed >= budget_s:
                stopped = "time"
                break
    model.eval()
    model.config.trained = {
        "data": str(data),
        "data_manifest": manifest,
        "train_config": asdict(config),
        "steps": step,
        "stopped": stopped,
        "wall_s": round(time.monotonic() - t0, 1),
        "device": "cpu",
        "torch_threads": config.threads,
    }
    report: dict[str, Any] = {
        "steps": step,
        "stopped": stopped,
        "wall_s": model.config.trained["wall_s"],
    }
    if evaluate is not None:
        report["val"] = evaluate()
        model.config.trained["val"] = report["val"]
    save_warp_model(model, out / "model")
    (out / "report.json").write_text(json.dumps(report, indent=1) + "\n")
    return report


def predict(
    model: WarpNet, images: np.ndarray, prompt: str = "cross the door", batch: int = 256
) -> np.ndarray:
    """The six numbers for N views (N x S x S x 3 uint8 at the model's size)."""
    i = model.prompt_index(prompt)
    out = []
    with torch.no_grad():
        for k in range(0, len(images), batch):
            x = _to_tensor(images[k : k + batch])
            out.append(model.denormalise(model(x, torch.full((x.shape[0],), i, dtype=torch.long))))
    return np.concatenate(out)


def _pe(a: np.ndarray, b: np.ndarray) -> float:
    d = a.astype(np.float64) - b.astype(np.float64)
    return float((d * d).sum() / (a.shape[0] * a.shape[1]))


def _zoom(rgb: np.ndarray, factor: float = 1.15) -> np.ndarray:
    h, w = rgb.shape[:2]
    M = np.array([[factor, 0, (1 - factor) * (w - 1) / 2], [0, factor, (1 - factor) * (h - 1) / 2]])
    return cv2.warpAffine(rgb, M, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


def evaluate_warp(model: WarpNet, val: Path) -> dict[str, Any]:
    """Subgoal quality on a held-out door-poses set (module docstring)."""
    ds = load_door_poses(val)
    if ds["manifest"]["split"] != "eval":  # type: ignore[index]
        raise ValueError(f"{val}: measure on held-out seeds (>= 1,000,000)")
    images, nxt, targets, K = ds["images"], ds["next_images"], ds["targets"], ds["K"]
    pred = predict(model, images)
    rows: dict[str, list[float]] = {"copy": [], "zoom_1.15": [], "warp_true": [], "warp_model": []}
    for img, goal, t, p in zip(images, nxt, targets, pred, strict=True):
        rows["copy"].append(_pe(img, goal))
        rows["zoom_1.15"].append(_pe(_zoom(img), goal))
        rows["warp_true"].append(_pe(warp_view(img, WarpParams.from_array(t), K), goal))
        rows["warp_model"].append(_pe(warp_view(img, WarpParams.from_array(p), K), goal))
    copy = np.array(rows["copy"])
    result: dict[str, Any] = {
        "pairs": len(copy),
        "seeds": sorted({int(s) for s in ds["seeds"]})[:1] + [int(ds["seeds"].max())],
    }
    for name, v in rows.items():
        a = np.array(v)
        result[name] = {
            "pe_mean": float(a.mean()),
            "of_copy": float(a.mean() / copy.mean()),
            "better_than_copy": float((a < copy).mean()) if name != "copy" else None,
        }
    err = np.abs(pred - targets)
    result["abs_error"] = {
        "translation_m": float(np.linalg.norm(pred[:, :3] - targets[:, :3], axis=1).mean()),
        "dyaw_deg": float(np.degrees(err[:, 3]).mean()),
        "wall_heading_deg": float(np.degrees(err[:, 4]).mean()),
        "wall_distance_m": float(err[:, 5].mean()),
    }
    return result
