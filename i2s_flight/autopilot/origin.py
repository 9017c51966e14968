"""Where the app's positions are measured from: home's x/y, and the ground's height.

Both backends reported LOCAL_POSITION_NED minus the latest HOME_POSITION. A real PX4 moves
home's altitude after take-off and on the ground (COM_HOME_EN; issue 16 #1: HOME_POSITION.z
changed 290 times in 825 s, range -3.3 to +1.5 m, steps up to 3 m), so the app's altitude
was off by up to 1.55 m in the air and 2.1 m on the ground, and the vehicle really climbed
to 3.9 m chasing it. Height is what the take-off, the arrival checks and the altitude fence
need, and it is height above the ground the vehicle stands on: the local z of the vehicle
while it was last on the ground and disarmed, frozen from arming to the next landing. Home's
x and y stay the horizontal origin (they do not move in flight).
"""

from __future__ import annotations

import math

import numpy as np


class PositionOrigin:
    """The reference point subtracted from the autopilot's local position (NED, metres).

    ``ground(p_local, on_ground)`` is called with each position: while ``on_ground`` (landed
    and disarmed) the ground's z follows the estimate; once armed it is frozen. Until a home
    arrives x/y are the local origin; until a position arrives on the ground, z is home's
    (or the local origin's)."""

    def __init__(self) -> None:
        self.home_local: np.ndarray | None = None
        self._ground_z: float = math.nan

    def home(self, home_local: np.ndarray) -> None:
        self.home_local = np.asarray(home_local, dtype=float).copy()

    def ground(self, p_local: np.ndarray, on_ground: bool) -> None:
        z = float(p_local[2])
        if on_ground and math.isfinite(z):
            self._ground_z = z

    def relative(self, p_local: np.ndarray) -> np.ndarray:
        ref = np.zeros(3) if self.home_local is None else self.home_local.copy()
        if math.isfinite(self._ground_z):
            ref[2] = self._ground_z
        return np.asarray(p_local, dtype=float) - ref
