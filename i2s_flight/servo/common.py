"""Small helpers every controller shares: observation checks, speed cap, damped solve, output."""

from __future__ import annotations

import time

import numpy as np

from i2s_flight.flow.checks import check_flow, check_rgb
from i2s_flight.servo.base import ServoObservation, ServoOutput
from i2s_flight.types import Frame, Twist

TIMING_KEYS = ("flow", "depth", "interaction", "optimisation", "total")


def check_observation(obs: ServoObservation) -> ServoObservation:
    """Goal (and previous frame, precomputed flow) valid and of the current image's size."""
    if not isinstance(obs, ServoObservation):
        raise ValueError(f"obs: expected a ServoObservation, got {type(obs).__name__}")
    if not isinstance(obs.current, Frame):
        raise ValueError(f"obs.current: expected a Frame, got {type(obs.current).__name__}")
    shape = obs.current.rgb.shape
    goal = check_rgb("obs.goal_rgb", obs.goal_rgb)
    if goal.shape != shape:
        raise ValueError(f"obs.goal_rgb: shape {goal.shape} differs from the current image {shape}")
    if obs.previous is not None and obs.previous.rgb.shape != shape:
        raise ValueError(
            f"obs.previous: image shape {obs.previous.rgb.shape} differs from the current image {shape}"
        )
    if obs.flow_to_goal is not None:
        check_flow("obs.flow_to_goal", obs.flow_to_goal, shape[0], shape[1])
    return obs


# Note on speed: an SVD-based ``np.linalg.lstsq`` / ``pinv`` of a tall (2N x 6) matrix, or a
# ``dot`` of two long vectors, goes through multi-threaded OpenBLAS; with the other core busy
# (flow, renderer, another process) each such call took ~8-16 ms here instead of 0.01-0.2 ms.
# The solves below work on the 6x6 normal matrix instead.


def pinv_solve(H: np.ndarray, g: np.ndarray, rcond: float = 1e-6) -> np.ndarray:
    """``pinv(H) g`` for a symmetric PSD ``H``; with ``H = L^T L``, ``g = L^T e`` this is
    ``pinv(L) e``. Eigenvalues below ``rcond^2`` times the largest (singular values of L below
    ``rcond`` times the largest) are dropped, so a rank-deficient L gives the minimum-norm
    solution, as ``pinv`` does."""
    w, V = np.linalg.eigh(H)
    keep = w > (rcond**2) * max(float(w[-1]), 0.0)
    if not keep.any():
        return np.zeros_like(g, dtype=np.float64)
    Vk = V[:, keep]
    return Vk @ ((Vk.T @ g) / w[keep])


def solve_damped(H: np.ndarray, g: np.ndarray, mu: float = 0.0) -> np.ndarray:
    """``(H + mu * diag(H))^-1 g`` with a DIAGONAL damping matrix; pseudo-inverse if singular."""
    A = H + mu * np.diag(np.diag(H))
    try:
        x = np.linalg.solve(A, g)
    except np.linalg.LinAlgError:
        return pinv_solve(A, g)
    return x if np.all(np.isfinite(x)) else pinv_solve(A, g)


def cap_translation(v6: np.ndarray, max_speed_m_s: float | None) -> np.ndarray:
    """Scale the whole twist so that its translational norm is at most ``max_speed_m_s``."""
    if max_speed_m_s is None:
        return v6
    n = float(np.linalg.norm(v6[:3]))
    return v6 * (max_speed_m_s / n) if n > max_speed_m_s else v6


def finish_output(
    twist: Twist,
    photometric_error: float,
    timings_s: dict[str, float],
    t_start: float,
    info: dict[str, float] | None = None,
) -> ServoOutput:
    """Check the twist is finite, add ``timings_s["total"]`` since ``t_start`` (perf_counter)."""
    v = twist.as_vector()
    if not np.all(np.isfinite(v)):
        raise FloatingPointError(f"controller produced a non-finite twist {v}")
    timings = {k: float(timings_s.get(k, 0.0)) for k in TIMING_KEYS[:-1]}
    timings["total"] = time.perf_counter() - t_start
    return ServoOutput(
        twist=twist,
        photometric_error=float(photometric_error),
        timings_s=timings,
        info=dict(info or {}),
    )
