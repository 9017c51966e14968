"""Procedural, tileable textures for the simulated scenes (numpy only, written as PNG).

Every texture is a pure function of ``(style, seed, size)``: the same arguments give the
same pixels on any machine. PNG files are cached under :func:`cache_dir` (override with
the ``I2S_TEXTURE_CACHE`` environment variable) and written atomically, so several
processes may build worlds at once.

Textures tile seamlessly (the noise is built in the Fourier domain, the patterns have a
period that divides the size), because the world meshes repeat them every ``tile_m``
metres. Detail is kept at 3 texels or coarser: TinyRenderer samples textures without
mip-maps, and very fine detail would alias and flicker under motion, which hurts flow.
"""

from __future__ import annotations

import colorsys
import hashlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

TEXTURE_VERSION = 3
DEFAULT_SIZE = 512

Painter = Callable[[np.random.Generator, int], np.ndarray]


def cache_dir() -> Path:
    d = Path(
        os.environ.get("I2S_TEXTURE_CACHE", Path(tempfile.gettempdir()) / "i2s_flight_textures")
    )
    d.mkdir(parents=True, exist_ok=True)
    return d


# ---------------------------------------------------------------------------- noise


def fractal_noise(
    rng: np.random.Generator,
    size: int,
    *,
    beta: float = 2.0,
    min_period_px: float = 3.0,
    max_period_px: float | None = None,
    stretch: tuple[float, float] = (1.0, 1.0),
) -> np.ndarray:
    """Tileable power-law noise (amplitude ~ k^-beta/2), zero mean, unit std, float32 HxW.

    ``stretch`` = (along x, along y) scales the frequency axes: (1, 8) gives streaks along x
    (wood grain).
    """
    white = rng.standard_normal((size, size))
    kx = np.fft.rfftfreq(size)[None, :] * stretch[1]
    ky = np.fft.fftfreq(size)[:, None] * stretch[0]
    k = np.sqrt(kx * kx + ky * ky)
    k_lo = 1.0 / (max_period_px if max_period_px else size)
    k_hi = 1.0 / min_period_px
    with np.errstate(divide="ignore"):
        amp = np.where(k > 0, np.power(np.maximum(k, k_lo), -beta / 2.0), 0.0)
    # Smooth low-pass so the finest detail is no finer than min_period_px.
    amp *= np.exp(-((k / k_hi) ** 4))
    out = np.fft.irfft2(np.fft.rfft2(white) * amp, s=(size, size))
    out -= out.mean()
    std = out.std()
    return (out / (std if std > 0 else 1.0)).astype(np.float32)


def _hsv(h: float, s: float, v: float) -> np.ndarray:
    return np.array(colorsys.hsv_to_rgb(h % 1.0, min(max(s, 0.0), 1.0), min(max(v, 0.0), 1.0)))


def _to_u8(img: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(img * 255.0), 0, 255).astype(np.uint8)


def _shade(base_rgb: np.ndarray, gain: np.ndarray) -> np.ndarray:
    return base_rgb[None, None, :] * gain[:, :, None]


# ---------------------------------------------------------------------------- styles


def plaster(rng: np.random.Generator, size: int) -> np.ndarray:
    """Painted plaster: a pale colour, cloudy blotches and a fine stipple."""
    base = _hsv(rng.uniform(), rng.uniform(0.08, 0.45), rng.uniform(0.6, 0.85))
    coarse = fractal_noise(rng, size, beta=3.0, min_period_px=24, max_period_px=size)
    mid = fractal_noise(rng, size, beta=2.0, min_period_px=6, max_period_px=96)
    fine = fractal_noise(rng, size, beta=1.0, min_period_px=3, max_period_px=12)
    gain = 1.0 + 0.16 * coarse + 0.12 * mid + 0.06 * fine
    tint = _hsv(rng.uniform(), 0.5, 1.0)
    blot = np.clip(fractal_noise(rng, size, beta=3.0, min_period_px=16), 0, None)[:, :, None]
    return _shade(base, gain) * (1.0 - 0.08 * blot) + 0.08 * blot * tint * base.mean()


def bricks(rng: np.random.Generator, size: int) -> np.ndarray:
    """Running-bond brickwork; per-brick tone, mortar joints, surface noise."""
    courses = int(rng.choice([8, 16]))
    per_row = int(rng.choice([4, 8])) if courses == 16 else int(rng.choice([2, 4]))
    bh, bw = size // courses, size // per_row
    mortar = max(2, bh // 7)
    hue = rng.uniform(0.0, 0.09) if rng.uniform() < 0.7 else rng.uniform()
    brick = _hsv(hue, rng.uniform(0.35, 0.7), rng.uniform(0.45, 0.7))
    joint = _hsv(rng.uniform(), rng.uniform(0.0, 0.15), rng.uniform(0.65, 0.85))
    yy, xx = np.mgrid[0:size, 0:size]
    row = yy // bh
    shift = np.where(row % 2 == 1, bw // 2, 0)
    col = ((xx + shift) // bw) % per_row
    tone = rng.uniform(0.75, 1.2, size=(courses, per_row))[row, col]
    in_joint = ((yy % bh) < mortar) | (((xx + shift) % bw) < mortar)
    noise = fractal_noise(rng, size, beta=1.5, min_period_px=3, max_period_px=64)
    img = _shade(brick, tone * (1.0 + 0.12 * noise))
    jimg = _shade(joint, 1.0 + 0.05 * noise)
    return np.where(in_joint[:, :, None], jimg, img)


def wallpaper(rng: np.random.Generator, size: int) -> np.ndarray:
    """Wallpaper: stripes of random widths and tones (not periodic: periodic patterns
    fool optical flow), scattered motifs and print noise."""
    a, b = rng.uniform(), rng.uniform(0.05, 0.25)
    c1 = _hsv(a, rng.uniform(0.1, 0.5), rng.uniform(0.65, 0.9))
    c2 = _hsv(a + b, rng.uniform(0.2, 0.6), rng.uniform(0.45, 0.75))
    # Stripe edges: random widths of 12-60 texels that sum to the size (so it tiles).
    widths = rng.uniform(12, 60, size=64)
    edges = np.cumsum(widths)
    edges = edges[edges < size - 12]
    edges = (
        np.rint(edges * size / (edges[-1] + rng.uniform(12, 60))).astype(int)
        if len(edges)
        else np.array([size // 2])
    )
    stripe = np.searchsorted(edges, np.arange(size), side="right")
    mix = rng.uniform(0.0, 1.0, size=len(edges) + 1)[stripe]
    img = (mix[:, None] * c1 + (1 - mix[:, None]) * c2)[None, :, :].repeat(size, axis=0)
    # Motifs: soft dots at random places (wrapped, so the tile stays seamless).
    motif = np.zeros((size, size), np.float32)
    for _ in range(int(rng.integers(40, 90))):
        cx, cy, r = rng.uniform(0, size), rng.uniform(0, size), rng.uniform(3, 9)
        half = int(np.ceil(1.5 * r)) + 1
        ys = np.arange(int(cy) - half, int(cy) + half + 1)
        xs = np.arange(int(cx) - half, int(cx) + half + 1)
        dot = np.clip(1.5 - np.hypot(xs[None, :] - cx, ys[:, None] - cy) / r, 0, 1).astype(
            np.float32
        )
        rows, cols = np.ix_(ys % size, xs % size)  # wrapped, so the tile stays seamless
        motif[rows, cols] = np.maximum(motif[rows, cols], dot)
    ink = _hsv(a + 0.5, rng.uniform(0.2, 0.6), rng.uniform(0.2, 0.5))
    img = img * (1 - motif[:, :, None]) + ink[None, None, :] * motif[:, :, None]
    noise = fractal_noise(rng, size, beta=2.0, min_period_px=3, max_period_px=128)
    return img * (1.0 + 0.12 * noise)[:, :, None]


def tiles(rng: np.random.Generator, size: int) -> np.ndarray:
    """Square floor tiles with grout; each tile its own tone and mottling."""
    n = int(rng.choice([4, 8]))
    t = size // n
    grout = max(2, t // 16)
    base = _hsv(rng.uniform(), rng.uniform(0.05, 0.5), rng.uniform(0.45, 0.8))
    alt = _hsv(rng.uniform(), rng.uniform(0.05, 0.5), rng.uniform(0.35, 0.8))
    g = _hsv(rng.uniform(), 0.05, rng.uniform(0.25, 0.6))
    yy, xx = np.mgrid[0:size, 0:size]
    r, c = yy // t, xx // t
    checker = ((r + c) % 2 == 1) if rng.uniform() < 0.5 else np.zeros_like(r, dtype=bool)
    tone = rng.uniform(0.85, 1.15, size=(n, n))[r, c]
    mottle = fractal_noise(rng, size, beta=2.0, min_period_px=4, max_period_px=t)
    img = np.where(checker[:, :, None], alt[None, None, :], base[None, None, :])
    img = img * (tone * (1.0 + 0.12 * mottle))[:, :, None]
    in_grout = ((yy % t) < grout) | ((xx % t) < grout)
    return np.where(in_grout[:, :, None], g[None, None, :], img)


def _grain(rng: np.random.Generator, size: int) -> np.ndarray:
    g = fractal_noise(rng, size, beta=2.0, min_period_px=3, max_period_px=size, stretch=(1.0, 12.0))
    rings = np.sin(6.0 * fractal_noise(rng, size, beta=3.0, min_period_px=8, stretch=(1.0, 6.0)))
    return 0.6 * g + 0.4 * rings.astype(np.float32)


def planks(rng: np.random.Generator, size: int) -> np.ndarray:
    """Wooden floor planks along x with staggered ends and grain."""
    rows = int(rng.choice([4, 8]))
    ph = size // rows
    segs = int(rng.choice([1, 2]))
    pl = size // segs
    wood = _hsv(rng.uniform(0.05, 0.11), rng.uniform(0.35, 0.7), rng.uniform(0.4, 0.75))
    yy, xx = np.mgrid[0:size, 0:size]
    row = yy // ph
    offs = (rng.integers(0, pl, size=rows))[row]
    col = ((xx + offs) // pl) % segs
    tone = rng.uniform(0.75, 1.2, size=(rows, segs))[row, col]
    grain = _grain(rng, size)
    img = _shade(wood, tone * (1.0 + 0.16 * grain))
    gap = ((yy % ph) < 2) | (((xx + offs) % pl) < 2)
    return np.where(gap[:, :, None], wood[None, None, :] * 0.35, img)


def wood(rng: np.random.Generator, size: int) -> np.ndarray:
    """Plain wood (door frames): grain only."""
    c = _hsv(rng.uniform(0.04, 0.12), rng.uniform(0.3, 0.75), rng.uniform(0.3, 0.8))
    return _shade(c, 1.0 + 0.18 * _grain(rng, size))


def painted(rng: np.random.Generator, size: int) -> np.ndarray:
    """Painted door leaf / furniture: a saturated colour with brush noise and scuffs."""
    c = _hsv(rng.uniform(), rng.uniform(0.2, 0.8), rng.uniform(0.35, 0.85))
    brush = fractal_noise(rng, size, beta=2.0, min_period_px=3, stretch=(1.0, 4.0))
    cloud = fractal_noise(rng, size, beta=3.0, min_period_px=16)
    return _shade(c, 1.0 + 0.08 * brush + 0.14 * cloud)


def fabric(rng: np.random.Generator, size: int) -> np.ndarray:
    """Woven fabric: a coarse weave with colour noise (upholstery, rugs)."""
    c = _hsv(rng.uniform(), rng.uniform(0.25, 0.75), rng.uniform(0.35, 0.8))
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32)
    period = float(rng.choice([8, 16]))
    weave = np.sin(2 * np.pi * xx / period) * np.sin(2 * np.pi * yy / period)
    cloud = fractal_noise(rng, size, beta=2.5, min_period_px=6)
    return _shade(c, 1.0 + 0.12 * weave + 0.15 * cloud)


STYLES: dict[str, Painter] = {
    "plaster": plaster,
    "bricks": bricks,
    "wallpaper": wallpaper,
    "tiles": tiles,
    "planks": planks,
    "wood": wood,
    "painted": painted,
    "fabric": fabric,
}
WALL_STYLES = ("plaster", "bricks", "wallpaper")
FLOOR_STYLES = ("tiles", "planks", "fabric")


def make_texture(style: str, seed: int, size: int = DEFAULT_SIZE) -> np.ndarray:
    """The texture's pixels, RGB uint8 (size x size x 3); pure in its arguments."""
    try:
        painter = STYLES[style]
    except KeyError:
        raise KeyError(
            f"unknown texture style {style!r}; known: {', '.join(sorted(STYLES))}"
        ) from None
    if not 16 <= size <= 4096:
        raise ValueError(f"texture size must be in 16..4096, got {size}")
    digest = hashlib.sha256(f"{style}:{seed}:{TEXTURE_VERSION}".encode()).digest()
    rng = np.random.default_rng(int.from_bytes(digest[:8], "little"))
    return _to_u8(painter(rng, size))


def texture_path(style: str, seed: int, size: int = DEFAULT_SIZE) -> Path:
    """A PNG of :func:`make_texture`, generated into the cache on first use."""
    path = cache_dir() / f"{style}_{seed}_{size}_v{TEXTURE_VERSION}.png"
    if not path.exists():
        rgb = make_texture(style, seed, size)
        fd, tmp = tempfile.mkstemp(suffix=".png", dir=path.parent)
        os.close(fd)
        try:
            if not cv2.imwrite(
                tmp, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_PNG_COMPRESSION, 1]
            ):
                raise OSError(f"could not write texture {tmp}")
            os.replace(tmp, path)
        finally:
            if os.path.exists(tmp):
                os.unlink(tmp)
    return path
