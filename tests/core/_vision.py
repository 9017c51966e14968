"""Shared scenes for the vision-core tests: a procedural room, rendered pairs with known motion."""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np
from numpy.typing import ArrayLike

from i2s_flight.servo.synthetic import TexturedRoom, pose_from_motion
from i2s_flight.types import Frame, Intrinsics

K128 = Intrinsics.from_fov(128, 128, 60.0)


@lru_cache(maxsize=4)
def room(seed: int = 3) -> TexturedRoom:
    return TexturedRoom(seed=seed, lo_m=(-1.2, -1.0, -1.0), hi_m=(1.2, 1.0, 3.0))


@lru_cache(maxsize=64)
def _render(
    seed: int, key: tuple[float, ...], width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    K = Intrinsics.from_fov(width, height, 60.0)
    return room(seed).render(pose_from_motion(np.array(key[:3]), np.array(key[3:])), K)


def frame_at(
    t_m: ArrayLike, rotvec: ArrayLike = (0.0, 0.0, 0.0), K: Intrinsics = K128, seed: int = 3
) -> Frame:
    """The room seen from camera pose (t_m, rotvec) relative to the room's reference pose."""
    key = tuple(
        float(a) for a in np.concatenate([np.asarray(t_m, float), np.asarray(rotvec, float)])
    )
    rgb, depth = _render(seed, key, K.width, K.height)
    return Frame(rgb.copy(), 0.0, K, depth_m=depth.copy())


def motion_pairs(n: int, t_norm_m: float, w_norm_rad: float, seed: int = 0) -> list[np.ndarray]:
    """``n`` random goal motions (6,) = (t, rotvec) in the current camera frame."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        t = rng.normal(size=3)
        w = rng.normal(size=3)
        out.append(
            np.concatenate([t_norm_m * t / np.linalg.norm(t), w_norm_rad * w / np.linalg.norm(w)])
        )
    return out


def cosine(a: np.ndarray, b: np.ndarray) -> float:
    return float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))


def textured(height: int = 96, width: int = 128, seed: int = 0) -> np.ndarray:
    """A smooth random RGB texture (uint8) for flow tests."""
    rng = np.random.default_rng(seed)
    noise = rng.uniform(0, 255, size=(height, width, 3)).astype(np.float32)
    img = cv2.GaussianBlur(noise, (0, 0), 2.0)
    img = (img - img.min()) / (img.max() - img.min()) * 255.0
    return img.astype(np.uint8)
