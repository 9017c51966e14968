"""The ranges of RTVS's options (:class:`~i2s_flight.servo.rtvs.RTVS`), checked in one
place so that a bad mission value fails at construction with the option's name."""

from __future__ import annotations

from typing import Any

import numpy as np

POSITIVE = ("horizon", "adaptive_pe", "adaptive_horizon_value", "dt_s", "init_sigma",
            "elite_min_sigma")  # fmt: skip
POSITIVE_OR_NONE = ("max_speed_m_s", "max_rate_rad_s", "depth_median_m", "vehicle_tau_s")
INTEGER_AT_LEAST = {"iterations": 0, "n_samples": 1, "stride": 1, "depth_baseline_steps": 1}
SELECTIONS = ("best", "mean", "lsq")


def check_rtvs_options(opts: dict[str, Any]) -> None:
    """Raise ``ValueError("RTVS.<name>: expected ..., got ...")`` for the first option out
    of its range; ``opts`` maps the constructor's parameter names to their values."""

    def fail(name: str, expected: str) -> None:
        raise ValueError(f"RTVS.{name}: expected {expected}, got {opts[name]!r}")

    for name in POSITIVE + POSITIVE_OR_NONE:
        x = opts[name]
        if x is None and name in POSITIVE_OR_NONE:
            continue
        if x is None or not (np.isfinite(x) and x > 0):
            fail(name, "finite and > 0")
    for name, lo in INTEGER_AT_LEAST.items():
        if int(opts[name]) != opts[name] or opts[name] < lo:
            fail(name, f"an integer >= {lo}")
    if opts["selection"] not in SELECTIONS:
        fail("selection", "'best', 'mean' or 'lsq'")
    if not np.isfinite(opts["init_mu"]):
        fail("init_mu", "finite")
    for name in ("delta_weight", "damping"):
        if not (np.isfinite(opts[name]) and opts[name] >= 0):
            fail(name, "finite and >= 0")
    ar = opts["action_range"]
    if ar is not None and (len(ar) != 2 or not all(np.isfinite(x) and x > 0 for x in ar)):
        fail("action_range", "(m/s, rad/s), each finite and > 0")
    threads = opts["blas_threads"]
    if threads is not None and (int(threads) != threads or threads < 1):
        fail("blas_threads", "None or an integer >= 1")
    elite = opts["elite"]
    if int(elite) != elite or not 0 <= elite <= opts["n_samples"]:
        fail("elite", "an integer in [0, n_samples]")
