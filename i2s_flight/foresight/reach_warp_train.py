"""Train the arm's ``reach_warp`` editor on a reach-poses dataset:
``i2s-flight train-foresight --kind reach-warp``.

The door's recipe (:mod:`~i2s_flight.foresight.warp_train`: regression of standardised
numbers, Huber loss, AdamW, cosine learning rate, colour augmentation, resumable
``OUT/checkpoint.pt``) with the seven numbers of
:mod:`~i2s_flight.foresight.reach_geometry` and, with ``views=2`` (multi-view, the
default), the overhead view stacked beside the wrist view. No mirroring: a mirrored
wrist view does not go with the unmirrored overhead view. :func:`evaluate_reach_warp`
measures a model on a held-out set: its pose errors (all views, and those within 3 cm of
the pre-grasp pose, where it must say "you are there") and the photometric error of its
subgoals to the view one oracle step ahead, against copying the view, a fixed 1.15x zoom
and the warp with the true numbers.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from i2s_flight.datasets.poses import load_reach_poses
from i2s_flight.foresight.reach_geometry import (
    PARAM_NAMES,
    POSE_INPUTS,
    ReachParams,
    pose_vector,
    rotation_error,
    warp_view,
)
from i2s_flight.foresight.warp_model import (
    REACH_MODEL_KIND,
    WarpNet,
    WarpNetConfig,
)
from i2s_flight.foresight.warp_train import _pe, _zoom, fit

NEAR_M = 0.03  # "near the pre-grasp pose": the judge's translation tolerance


@dataclass(frozen=True)
class ReachWarpTrainConfig:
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
    views: int = 2  # 1: the wrist view only; 2: wrist and overhead (multi-view)
    pose_input: bool = False  # also the arm's own wrist-camera pose (its kinematics)
    step_m: float = 0.1  # the editor's step toward the pre-grasp pose (documentation)
    step_rad: float = 0.2


def _augment(x: torch.Tensor, views: int, rng: np.random.Generator) -> torch.Tensor:
    """Brightness, contrast, colour gains (the same for every view of a sample: one
    scene's light) and pixel noise."""
    n = x.shape[0]
    gain = torch.from_numpy(rng.uniform(0.75, 1.25, size=(n, 1, 1, 1)).astype(np.float32))
    tint = torch.from_numpy(rng.uniform(0.9, 1.1, size=(n, 3, 1, 1)).astype(np.float32))
    contrast = torch.from_numpy(rng.uniform(0.8, 1.2, size=(n, 1, 1, 1)).astype(np.float32))
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    x = ((x - mean) * contrast + mean) * gain * tint.repeat(1, views, 1, 1)
    x = x + 0.02 * torch.randn_like(x)
    return x.clamp(0.0, 1.0)


def _to_tensor(images: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(images).permute(0, 3, 1, 2).float() / 255.0


def stack_views(wrist: np.ndarray, overhead: np.ndarray | None, views: int) -> torch.Tensor:
    """N x 3V x S x S in [0, 1] from N wrist views and (multi-view) N overhead views."""
    x = _to_tensor(wrist)
    if views == 1:
        return x
    if overhead is None:
        raise ValueError("a multi-view model needs the overhead view")
    return torch.cat([x, _to_tensor(overhead)], dim=1)


def train_reach_warp(
    data: Path,
    out: Path,
    config: ReachWarpTrainConfig,
    val: Path | None = None,
    progress: Callable[[str], None] = print,
) -> dict[str, Any]:
    if config.views not in (1, 2):
        raise ValueError(f"views: 1 (wrist) or 2 (wrist and overhead), got {config.views}")
    torch.set_num_threads(config.threads)
    ds = load_reach_poses(data)
    manifest: dict[str, Any] = ds["manifest"]  # type: ignore[assignment]
    if manifest["split"] != "train":
        raise ValueError(f"{data}: an {manifest['split']!r} set; train on seeds < 1,000,000")
    images, targets = ds["images"], ds["targets"].astype(np.float64)
    overhead, scene_of, task_of = ds["overhead"], ds["scene_of"], ds["tasks"]
    mean, std = targets.mean(0), targets.std(0) + 1e-6
    net_cfg = WarpNetConfig(
        size=int(images.shape[1]),
        channels=tuple(config.channels),
        hidden=config.hidden,
        prompts=tuple(manifest["prompts"]),
        target_mean=tuple(float(v) for v in mean),
        target_std=tuple(float(v) for v in std),
        spacing_m=config.step_m,
        kind=REACH_MODEL_KIND,
        params=PARAM_NAMES,
        views=config.views,
        pose_inputs=POSE_INPUTS if config.pose_input else 0,
    )
    torch.manual_seed(config.seed)
    model = WarpNet(net_cfg)
    y_all = torch.from_numpy(((targets - mean) / std).astype(np.float32))
    prompts_all = torch.from_numpy(task_of.astype(np.int64))
    pose_all = torch.from_numpy(pose_vector(ds["T_base_cam"])) if config.pose_input else None

    def batch_loss(rng: np.random.Generator) -> torch.Tensor:
        idx = rng.integers(0, len(images), size=config.batch_size)
        x = _augment(
            stack_views(images[idx], overhead[scene_of[idx]], config.views), config.views, rng
        )
        pose = None if pose_all is None else pose_all[idx]
        prediction = model(x, prompts_all[idx], pose)
        return torch.nn.functional.smooth_l1_loss(prediction, y_all[idx], beta=0.5)

    evaluate = None if val is None else lambda: evaluate_reach_warp(model, val)
    return fit(model, batch_loss, config, data, manifest, out, evaluate, progress)


def predict(
    model: WarpNet,
    wrist: np.ndarray,
    overhead: np.ndarray | None,
    prompt_index: np.ndarray,
    T_base_cam: np.ndarray | None = None,
    batch: int = 256,
) -> np.ndarray:
    """The seven numbers for N views (N x S x S x 3 uint8 at the model's size); models
    that read the arm's pose take it from ``T_base_cam`` (N x 4 x 4)."""
    out = []
    poses = None if T_base_cam is None else torch.from_numpy(pose_vector(T_base_cam))
    with torch.no_grad():
        for k in range(0, len(wrist), batch):
            sl = slice(k, k + batch)
            x = stack_views(
                wrist[sl], None if overhead is None else overhead[sl], model.config.views
            )
            p = torch.from_numpy(np.asarray(prompt_index[sl], dtype=np.int64))
            pose = None if poses is None or not model.config.pose_inputs else poses[sl]
            out.append(model.denormalise(model(x, p, pose)))
    return np.concatenate(out)


def evaluate_reach_warp(model: WarpNet, val: Path) -> dict[str, Any]:
    """Pose errors and subgoal quality on a held-out reach-poses set (module docstring)."""
    ds = load_reach_poses(val)
    manifest: dict[str, Any] = ds["manifest"]  # type: ignore[assignment]
    if manifest["split"] != "eval":
        raise ValueError(f"{val}: measure on held-out seeds (>= 1,000,000)")
    if tuple(manifest["prompts"]) != model.config.prompts:
        raise ValueError(f"{val}: its tasks' prompts differ from the model's")
    images, nxt, targets, K = ds["images"], ds["next_images"], ds["targets"], ds["K"]
    step_m, step_rad = manifest["step_m"], manifest["step_rad"]
    overhead = ds["overhead"][ds["scene_of"]]
    pred = predict(model, images, overhead, ds["tasks"], ds["T_base_cam"])
    t_err = np.linalg.norm(pred[:, :3] - targets[:, :3], axis=1)
    r_err = np.degrees([rotation_error(p[3:6], t[3:6]) for p, t in zip(pred, targets, strict=True)])
    near = np.linalg.norm(targets[:, :3], axis=1) < NEAR_M
    rows: dict[str, list[float]] = {"copy": [], "zoom_1.15": [], "warp_true": [], "warp_model": []}
    for img, goal, t, p in zip(images, nxt, targets, pred, strict=True):
        true, guess = ReachParams.from_array(t), ReachParams.from_array(p)
        rows["copy"].append(_pe(img, goal))
        rows["zoom_1.15"].append(_pe(_zoom(img), goal))
        rows["warp_true"].append(
            _pe(warp_view(img, true, true.step_fraction(step_m, step_rad), K), goal)
        )
        f = guess.step_fraction(step_m, step_rad)
        rows["warp_model"].append(_pe(warp_view(img, guess, f, K), goal))
    copy = np.array(rows["copy"])
    result: dict[str, Any] = {
        "pairs": len(copy),
        "seeds": [int(ds["seeds"].min()), int(ds["seeds"].max())],
        "views": model.config.views,
        "pose_input": bool(model.config.pose_inputs),
    }
    for name, v in rows.items():
        a = np.array(v)
        result[name] = {
            "pe_mean": float(a.mean()),
            "of_copy": float(a.mean() / copy.mean()),
            "better_than_copy": float((a < copy).mean()) if name != "copy" else None,
        }
    result["pose_error"] = {
        "translation_m_mean": float(t_err.mean()),
        "translation_m_median": float(np.median(t_err)),
        "rotation_deg_mean": float(r_err.mean()),
        "near": int(near.sum()),
        "near_translation_m_mean": float(t_err[near].mean()) if near.any() else None,
        "near_rotation_deg_mean": float(r_err[near].mean()) if near.any() else None,
        "standoff_m_mean": float(np.abs(pred[:, 6] - targets[:, 6]).mean()),
    }
    per_task = {}
    for i, name in enumerate(manifest["tasks"]):
        m = ds["tasks"] == i
        per_task[name] = {
            "translation_m_mean": float(t_err[m].mean()),
            "rotation_deg_mean": float(r_err[m].mean()),
        }
    result["per_task"] = per_task
    return result
