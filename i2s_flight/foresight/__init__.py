"""Subgoal generators behind the Foresight protocol, chosen by name from ``FORESIGHTS``.

Registered: ``final-image`` (one fixed goal image; the RTVS baseline), ``ip2p`` (the
learned InstructPix2Pix model from a local folder; torch loads on first use), ``warp``
(the learned warp editor that flies the door by default; torch loads on first use), ``oracle``
(PRIVILEGED simulator foresight over Zenoh) and ``remote`` (a foresight service over
Zenoh); the last two are imported only when one is built, so this package stays free of
Zenoh and the simulator.
"""

from __future__ import annotations

from typing import Any

from i2s_flight.foresight import (
    final_image,  # noqa: F401  (registers final-image)
    ip2p,  # noqa: F401  (registers "ip2p"; imports no torch)
    reach_warp,  # noqa: F401  (registers "reach_warp", the shipped reach editor; no torch)
    warp,  # noqa: F401  (registers "warp", the shipped door editor; imports no torch)
)
from i2s_flight.foresight.base import (
    FORESIGHTS,
    Foresight,
    ForesightError,
    ForesightTimeout,
    Observation,
    Subgoal,
    check_subgoal,
    imagine_checked,
    subgoal_difference,
)
from i2s_flight.foresight.final_image import FinalImageForesight


@FORESIGHTS.register("oracle")
def _oracle(**options: Any) -> Foresight:
    """PRIVILEGED: ``i2s_flight.foresight.oracle.OracleForesight(**options)`` (imports Zenoh)."""
    from i2s_flight.foresight.oracle import OracleForesight

    return OracleForesight(**options)


@FORESIGHTS.register("remote")
def _remote(**options: Any) -> Foresight:
    """``i2s_flight.foresight.remote.RemoteForesight(**options)``: subgoals from a foresight
    service (``i2s-flight foresight serve``) over Zenoh (imports Zenoh when built)."""
    from i2s_flight.foresight.remote import RemoteForesight

    return RemoteForesight(**options)


def make_foresight(name: str, **options: Any) -> Foresight:
    """Build a registered foresight backend, e.g. ``make_foresight("final-image", image=p)``."""
    return FORESIGHTS.create(name, **options)


__all__ = [
    "FORESIGHTS",
    "FinalImageForesight",
    "Foresight",
    "ForesightError",
    "ForesightTimeout",
    "Observation",
    "Subgoal",
    "check_subgoal",
    "imagine_checked",
    "make_foresight",
    "subgoal_difference",
]
