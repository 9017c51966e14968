"""The dataset's images: RGB PNG encode and read, the size from the header, SHA-256."""

from __future__ import annotations

import hashlib
import struct
from pathlib import Path

import cv2
import numpy as np

_PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"

# ---------------------------------------------------------------------------- images


def encode_png(rgb: np.ndarray) -> bytes:
    """PNG bytes of an HxWx3 uint8 RGB image (deterministic: same pixels, same bytes)."""
    a = np.asarray(rgb)
    if a.dtype != np.uint8 or a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"encode_png: expected HxWx3 uint8, got {a.shape} {a.dtype}")
    ok, buf = cv2.imencode(".png", np.ascontiguousarray(a[:, :, ::-1]))
    if not ok:
        raise ValueError("encode_png: OpenCV could not encode the image")
    return buf.tobytes()


def read_png(path: Path | str) -> np.ndarray:
    """HxWx3 uint8 RGB; ValueError naming the file if it does not decode."""
    data = np.fromfile(str(path), dtype=np.uint8)
    bgr = cv2.imdecode(data, cv2.IMREAD_COLOR) if data.size else None
    if bgr is None:
        raise ValueError(f"{path}: not a readable PNG")
    return np.ascontiguousarray(bgr[:, :, ::-1])


def png_size(path: Path | str) -> tuple[int, int]:
    """(width, height) from the PNG header, without decoding."""
    with open(path, "rb") as f:
        head = f.read(24)
    if len(head) < 24 or head[:8] != _PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise ValueError(f"{path}: not a PNG file")
    w, h = struct.unpack(">II", head[16:24])
    return int(w), int(h)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()
