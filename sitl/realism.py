"""What the real autopilots do that a perfect simulator would not (issue 16).

A real PX4 (v1.18, SIH) and a real ArduCopter (4.7) were flown against the app; against a
friendlier shim every mission passed and against them most failed. The shim is therefore
strict by default; ``SimConfig(ideal=True)`` (``i2s-flight sitl --ideal``) turns these
off for unit tests that need an exact vehicle.

- **Pre-arm phase.** After a cold boot the estimator aligns before the vehicle may arm:
  PX4 answered ARM with TEMPORARILY_REJECTED ("Arming denied: Resolve system health
  failures first", "Preflight Fail: heading estimate not stable") for about 4.3 s;
  ArduCopter refused with FAILED and "Arm: ..." texts for about 42 s. SYS_STATUS shows the
  pre-arm check unhealthy meanwhile (PX4 only in ``health``, ArduCopter in all three masks).
- **Streams only when asked (ArduCopter).** A real ArduCopter sends nothing but HEARTBEAT
  until a client asks: REQUEST_DATA_STREAM (28 message types at 4 Hz for "all") or
  SET_MESSAGE_INTERVAL per message. PX4 streams its set unasked.
- **Home only once set (ArduCopter).** A real ArduCopter sends no HOME_POSITION until its
  EKF has an origin (about 20 s after a cold boot, half of its 42 s pre-arm phase); a
  REQUEST_MESSAGE for it is ACCEPTED and answered with nothing. The shim sets home at the
  same fraction of its own pre-arm phase.
- **Booting (ArduCopter).** Its HEARTBEAT says MAV_STATE_BOOT while it initialises, then
  STANDBY on the ground (armed too) and ACTIVE in the air; the shim says BOOT for its
  first ``ARDUPILOT_BOOT_S`` of sim time (an approximation of the real init).
- **Home moves (PX4).** COM_HOME_EN: PX4 moved HOME_POSITION's altitude after take-off
  (290 changes in 825 s, range -3.3 to +1.5 m, steps up to 3 m), and it stays where it
  went after landing; arming sets it again.
- **The estimate is not the truth (both).** The position PX4 reported was up to 1.2 m from
  SIH's truth, and the vehicle drifted 0.3-1.4 m in a 3 s hold. The shim reports, and
  controls on, an estimate with a bounded horizontal drift and correlated altitude noise
  (:mod:`sitl.estimator`; magnitudes in :data:`ESTIMATOR_DEFAULTS`).

The shim's pre-arm times are drawn per seed: PX4 3.5-5.0 s (the real one: 4.3 s);
ArduCopter 8-12 s of sim time, shorter than the real 42 s so that test flights stay short
(``prearm_s`` sets any other value).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sitl.estimator import EstimatorNoise

PREARM_RANGE_S = {"px4": (3.5, 5.0), "ardupilot": (8.0, 12.0)}
PREARM_TEXTS = {
    "px4": (
        "Arming denied: Resolve system health failures first",
        "Preflight Fail: heading estimate not stable",
    ),
    "ardupilot": ("Arm: AHRS: waiting for the EKF to settle",),
}
HOME_SET_FRACTION = 20.0 / 42.0  # ArduCopter: home at ~20 s of a ~42 s pre-arm phase
ARDUPILOT_BOOT_S = 2.0
HOME_STEP_PERIOD_S = 2.8  # 290 changes in 825 s
HOME_OFFSET_RANGE_M = (-3.3, 1.5)
HOME_STEP_SIGMA_M = 0.8
# Near the lower end of the real ones, measured with this model (40 seeds, 60 s, 3 s windows
# after 20 s): the true vehicle's drift in a 3 s position hold median 0.28 m, 90 % below
# 0.49 m (SIH: 0.3-1.4 m); the estimate's horizontal error median 0.40 m, at most 1.0 m
# (the bound; PX4: up to 1.2 m); the reported position moves by itself at median 0.13 m/s;
# altitude noise 5 cm (1 s correlation), a small GPS/baro share.
ESTIMATOR_DEFAULTS = EstimatorNoise(
    drift_sigma_m_s=0.16,
    drift_tau_s=3.0,
    pull_tau_s=3.0,
    max_xy_m=1.0,
    alt_sigma_m=0.05,
    alt_tau_s=1.0,
)


@dataclass(frozen=True)
class Realism:
    prearm_s: float = 0.0
    home_moves: bool = False
    streams_only_when_asked: bool = False  # ArduCopter: HEARTBEAT only until asked
    # PX4: its real stream sets per port (sitl/mavlink_px4_streams.py, about 3x the
    # messages); ideal keeps the shim's light set so protocol tests stay cheap under load.
    px4_stream_sets: bool = False
    seed: int = 0
    home_set_s: float = 0.0  # ArduCopter: no HOME_POSITION before this (sim s)
    boot_s: float = 0.0  # ArduCopter: HEARTBEAT system_status BOOT before this (sim s)
    estimator: EstimatorNoise = EstimatorNoise()  # none: the autopilot reports the truth

    @classmethod
    def for_sim(
        cls,
        autopilot: str,
        seed: int,
        ideal: bool = False,
        prearm_s: float | None = None,
        estimator: EstimatorNoise | None = None,
    ) -> Realism:
        """``estimator`` None: :data:`ESTIMATOR_DEFAULTS` when strict, none when ideal."""
        if ideal:
            return cls(
                prearm_s=0.0 if prearm_s is None else prearm_s,
                home_moves=False,
                estimator=estimator or EstimatorNoise.none(),
                seed=seed,
            )
        if prearm_s is None:
            lo, hi = PREARM_RANGE_S[autopilot]
            prearm_s = float(np.random.default_rng([seed, 0x9A3]).uniform(lo, hi))
        return cls(
            prearm_s=prearm_s,
            home_moves=autopilot == "px4",
            streams_only_when_asked=autopilot == "ardupilot",
            px4_stream_sets=autopilot == "px4",
            seed=seed,
            home_set_s=prearm_s * HOME_SET_FRACTION if autopilot == "ardupilot" else 0.0,
            boot_s=ARDUPILOT_BOOT_S if autopilot == "ardupilot" else 0.0,
            estimator=ESTIMATOR_DEFAULTS if estimator is None else estimator,
        )


class HomeDrift:
    """The altitude offset of the reported home: a bounded random walk in the air, every
    ``HOME_STEP_PERIOD_S`` of sim time; zero again at each arming; kept after landing."""

    def __init__(self, realism: Realism) -> None:
        self.enabled = realism.home_moves
        self._rng = np.random.default_rng([realism.seed, 0x40E])
        self.offset_z_m = 0.0
        self._next_t_s = math.inf
        self._armed_at_s = -math.inf
        self.changes = 0

    def update(self, t_s: float, armed_at_s: float, in_air: bool) -> float:
        if not self.enabled:
            return 0.0
        if armed_at_s != self._armed_at_s:  # a new arming sets home where the vehicle stands
            self._armed_at_s = armed_at_s
            self.offset_z_m, self._next_t_s = 0.0, math.inf
        if in_air:
            if not math.isfinite(self._next_t_s):
                self._next_t_s = t_s + HOME_STEP_PERIOD_S
            elif t_s >= self._next_t_s:
                lo, hi = HOME_OFFSET_RANGE_M
                step = float(self._rng.normal(0.0, HOME_STEP_SIGMA_M))
                self.offset_z_m = min(max(self.offset_z_m + step, lo), hi)
                self._next_t_s = t_s + HOME_STEP_PERIOD_S
                self.changes += 1
        return self.offset_z_m
