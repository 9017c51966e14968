"""Hypothesis settings for the fuzz tests: bounded in the default run, longer on demand.

``I2S_FUZZ_PROFILE=ci-long pytest tests/fuzz`` runs every property with 20 times the
examples (minutes, not seconds). Both profiles are registered with hypothesis too
(``fuzz``, ``ci-long``), so ``--hypothesis-profile`` shows them, but the tests take their
example counts from :func:`fuzz_settings`, which reads the variable.
"""

from __future__ import annotations

import os

from hypothesis import HealthCheck, settings

PROFILE_ENV = "I2S_FUZZ_PROFILE"
SCALE = {"fuzz": 1, "ci-long": 20}

_COMMON = {
    "deadline": None,  # a loaded CI box is slow now and then; hangs are the fuzzer's job
    "suppress_health_check": [HealthCheck.too_slow, HealthCheck.data_too_large],
    "print_blob": True,  # a failure prints the @reproduce_failure line
}
settings.register_profile("fuzz", **_COMMON)
settings.register_profile("ci-long", **_COMMON)


def profile() -> str:
    name = os.environ.get(PROFILE_ENV, "fuzz")
    if name not in SCALE:
        raise ValueError(f"{PROFILE_ENV}: expected one of {sorted(SCALE)}, got {name!r}")
    return name


def fuzz_settings(examples: int) -> settings:
    """``examples`` in the default run, :data:`SCALE` times that under ``ci-long``."""
    name = profile()
    return settings(settings.get_profile(name), max_examples=examples * SCALE[name])
