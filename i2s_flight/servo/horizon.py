"""RTVS' horizon model with the vehicle's velocity response.

RTVS predicts the image motion of a twist held constant over its horizon ``T = H dt``, as if
the camera took the commanded velocity at once. A multirotor does not: its velocity follows
the setpoint with a lag (the door-world SITL, like a tuned PX4: first order, time constant
about 0.65 s, fitted to a flight's setpoints and velocities). With the usual horizon of
0.6 s the servo is then as fast as the vehicle's own response, so it overshoots each subgoal
by 6-9 cm and comes back.

With a first-order velocity ``dv/dt = (q - v) / tau`` a command ``q`` held over ``T`` moves
the camera by ``(T - beta) q + beta v0``, ``beta = tau (1 - exp(-T / tau))``: the current
velocity ``v0`` carries the vehicle ``beta v0`` whatever is commanded. The flow the command
must still make is the target minus that, over the effective horizon ``T - beta``: the law
brakes before the subgoal instead of after it.
"""

from __future__ import annotations

import math

import numpy as np


def carry_on(
    G: np.ndarray,
    b: np.ndarray,
    c: float,
    horizon_steps: float,
    dt_s: float,
    tau_s: float,
    a_now: np.ndarray,
) -> tuple[np.ndarray, float, float]:
    """The quadratic model ``|h A a - f|^2`` (``G = A^T A``, ``b = A^T f``, ``c = f^T f``)
    rewritten for a vehicle that moves at ``a_now`` (network units per step) and responds with
    time constant ``tau_s``: returns (``b'``, ``c'``, ``h'``) of ``|h' A a - (f - k A a_now)|^2``
    with ``k = beta / dt_s`` and ``h' = (T - beta) / dt_s``."""
    if not (math.isfinite(tau_s) and tau_s > 0):
        raise ValueError(f"carry_on: tau_s must be finite and > 0, got {tau_s}")
    T = horizon_steps * dt_s
    beta = tau_s * (1.0 - math.exp(-T / tau_s))
    k = beta / dt_s
    a = np.asarray(a_now, dtype=np.float64)
    Ga = G @ a
    b2 = b - k * Ga
    c2 = max(c - 2.0 * k * float(a @ b) + k * k * float(a @ Ga), 0.0)
    return b2, c2, max((T - beta) / dt_s, 1e-3)


def move_suppression(
    G: np.ndarray, b: np.ndarray, c: float, h: float, w: np.ndarray, a_prev: np.ndarray
) -> tuple[np.ndarray, np.ndarray, float]:
    """MPC's move suppression on the quadratic ``h^2 a^T G a - 2 h a^T b + c``: adds
    ``sum_i w_i (a_i - a_prev_i)^2`` (the change from the last action, weighted per DoF)
    and returns the new ``(G, b, c)``, a quadratic in ``a`` again."""
    w = np.asarray(w, dtype=np.float64)
    a_prev = np.asarray(a_prev, dtype=np.float64)
    return G + np.diag(w) / (h * h), b + w * a_prev / h, c + float(w @ (a_prev * a_prev))
