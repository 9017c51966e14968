"""Point-feature interaction matrix on a sampled pixel grid (normalised image coordinates).

For a point at normalised coordinates ``(x, y)`` and depth ``Z`` (camera frame, OpenCV optical
axes) and a camera twist ``v = (vx, vy, vz, wx, wy, wz)`` in the camera frame, the image motion
is ``(dx/dt, dy/dt) = (Lx v, Ly v)`` with::

    Lx = [-1/Z,    0, x/Z,    x*y, -(1+x^2),  y]
    Ly = [   0, -1/Z, y/Z, 1+y^2,     -x*y,  -x]

Rows are interleaved per point: ``L[2i] = Lx_i``, ``L[2i+1] = Ly_i``, so ``(L v).reshape(N, 2)``
is a per-point ``(dx, dy)`` and ``flow_px[i]`` flattens onto the same order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from i2s_flight.types import Intrinsics


@dataclass(frozen=True)
class SampleGrid:
    """Pixels sampled on a regular grid, with their normalised coordinates from the real K.

    ``u_px`` / ``v_px`` are integer column / row indices (N,); ``x`` / ``y`` are
    ``(u - cx) / fx`` and ``(v - cy) / fy`` (N,).
    """

    u_px: np.ndarray
    v_px: np.ndarray
    x: np.ndarray
    y: np.ndarray
    intrinsics: Intrinsics
    stride: int

    @property
    def n(self) -> int:
        return int(self.u_px.shape[0])

    def sample(self, image: np.ndarray) -> np.ndarray:
        """Values of an HxW or HxWxC array at the grid: (N,) or (N, C)."""
        h, w = self.intrinsics.height, self.intrinsics.width
        if image.shape[:2] != (h, w):
            raise ValueError(
                f"SampleGrid.sample: array of shape {image.shape} does not match the {w}x{h} grid image"
            )
        return image[self.v_px, self.u_px]


def make_grid(intrinsics: Intrinsics, stride: int = 8, margin_px: int | None = None) -> SampleGrid:
    """Every ``stride``-th pixel, ``margin_px`` (default ``stride // 2``) away from the border."""
    if stride < 1:
        raise ValueError(f"make_grid.stride: expected >= 1, got {stride}")
    margin = stride // 2 if margin_px is None else margin_px
    w, h = intrinsics.width, intrinsics.height
    if margin < 0 or 2 * margin >= min(w, h):
        raise ValueError(f"make_grid.margin_px: {margin} leaves no pixel in a {w}x{h} image")
    cols = np.arange(margin, w - margin, stride)
    rows = np.arange(margin, h - margin, stride)
    vv, uu = np.meshgrid(rows, cols, indexing="ij")
    u_px, v_px = uu.reshape(-1), vv.reshape(-1)
    x, y = normalise_pixels(u_px, v_px, intrinsics)
    return SampleGrid(u_px=u_px, v_px=v_px, x=x, y=y, intrinsics=intrinsics, stride=stride)


def normalise_pixels(
    u_px: np.ndarray, v_px: np.ndarray, intrinsics: Intrinsics
) -> tuple[np.ndarray, np.ndarray]:
    """Pixel (column u, row v) -> normalised (x, y) with the real intrinsics (no H/W swap)."""
    x = (np.asarray(u_px, dtype=np.float64) - intrinsics.cx) / intrinsics.fx
    y = (np.asarray(v_px, dtype=np.float64) - intrinsics.cy) / intrinsics.fy
    return x, y


def interaction_matrix(x: ArrayLike, y: ArrayLike, depth_m: ArrayLike) -> np.ndarray:
    """L (2N x 6), rows interleaved (Lx_0, Ly_0, Lx_1, ...); depths must be finite and > 0."""
    x = np.asarray(x, dtype=np.float64).reshape(-1)
    y = np.asarray(y, dtype=np.float64).reshape(-1)
    z = np.broadcast_to(np.asarray(depth_m, dtype=np.float64), x.shape).reshape(-1)
    if x.shape != y.shape:
        raise ValueError(f"interaction_matrix: x {x.shape} and y {y.shape} differ in length")
    if not np.all(np.isfinite(z) & (z > 0)):
        bad = z[~(np.isfinite(z) & (z > 0))]
        raise ValueError(f"interaction_matrix.depth_m: expected finite and > 0, got e.g. {bad[:3]}")
    inv_z = 1.0 / z
    L = np.empty((2 * x.shape[0], 6), dtype=np.float64)
    Lx, Ly = L[0::2], L[1::2]
    Lx[:, 0] = -inv_z
    Lx[:, 1] = 0.0
    Lx[:, 2] = x * inv_z
    Lx[:, 3] = x * y
    Lx[:, 4] = -(1.0 + x * x)
    Lx[:, 5] = y
    Ly[:, 0] = 0.0
    Ly[:, 1] = -inv_z
    Ly[:, 2] = y * inv_z
    Ly[:, 3] = 1.0 + y * y
    Ly[:, 4] = -x * y
    Ly[:, 5] = -x
    return L


def focal_px(K: Intrinsics | np.ndarray) -> np.ndarray:
    """(fx, fy) from an :class:`Intrinsics` or a 3x3 camera matrix."""
    if isinstance(K, Intrinsics):
        return np.array([K.fx, K.fy])
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"K: expected Intrinsics or a 3x3 matrix with fx, fy > 0, got {K!r}")
    return np.array([K[0, 0], K[1, 1]])


def flow_px_to_normalised(flow_px: np.ndarray, K: Intrinsics | np.ndarray) -> np.ndarray:
    """(..., 2) pixel displacements -> normalised displacements (divide by fx, fy)."""
    return np.asarray(flow_px, dtype=np.float64) / focal_px(K)


def flow_normalised_to_px(flow_n: np.ndarray, K: Intrinsics | np.ndarray) -> np.ndarray:
    """(..., 2) normalised displacements -> pixels (multiply by fx, fy)."""
    return np.asarray(flow_n, dtype=np.float64) * focal_px(K)


def predicted_flow_normalised(L: np.ndarray, v_cam: np.ndarray) -> np.ndarray:
    """Image motion (N, 2) in normalised units of the camera twist ``v_cam`` (6,)."""
    v = np.asarray(v_cam, dtype=np.float64).reshape(6)
    return (L @ v).reshape(-1, 2)


def predicted_flow_px(L: np.ndarray, v_cam: np.ndarray, K: Intrinsics | np.ndarray) -> np.ndarray:
    """Image motion (N, 2) in pixels of the camera twist ``v_cam`` (6,): ``L v`` times (fx, fy)."""
    return flow_normalised_to_px(predicted_flow_normalised(L, v_cam), K)
