"""The quadrotor's parameters (:class:`QuadParams`), its state (:class:`VehicleState`,
NED / FRD) and what it is told to do (:class:`ControlTarget`: PX4 setpoint semantics,
NaN = not controlled). The vehicle itself is :mod:`sitl.vehicle`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from i2s_flight.frames import matrix_to_euler, quat_to_matrix

GRAVITY_M_S2 = 9.80665
ControlMode = Literal["idle", "setpoint", "rates"]
CONTROL_MODES: tuple[str, ...] = ("idle", "setpoint", "rates")

_SQRT1_2 = math.sqrt(0.5)
_NAN = float("nan")


def _nan3() -> np.ndarray:
    return np.full(3, np.nan)


def _vec3(name: str, value: object) -> np.ndarray:
    a = np.asarray(value, dtype=np.float64)
    if a.shape != (3,):
        shape = a.shape
        a = a.reshape(-1)
        if a.shape != (3,):
            raise ValueError(f"{name}: expected 3 components, got shape {shape}")
    return a


@dataclass
class QuadParams:
    """Airframe, limits and gains. Gains carry PX4's parameter names and PX4-like values.

    The rate controller's output is a normalised torque in [-1, 1] per axis as in
    PX4; ``arm_length_m`` and ``yaw_moment_coeff_m`` turn it into N m through the
    quad-X mixer (u = 1 moves each motor by half its range).
    """

    mass_kg: float = 1.5
    inertia_diag_kg_m2: tuple[float, float, float] = (0.029, 0.029, 0.055)
    drag_lin_N_per_m_s: tuple[float, float, float] = (0.30, 0.30, 0.45)  # body FRD axes
    thrust_to_weight: float = 2.5
    motor_tau_s: float = 0.02  # first-order lag of each motor's thrust (hence of thrust/torque)
    rate_hz: float = 250.0  # controller + integration rate
    arm_length_m: float = 0.25  # centre to rotor, quad X
    yaw_moment_coeff_m: float = 0.016  # rotor drag torque / rotor thrust
    crash_speed_m_s: float = 4.0  # vertical touchdown speed above which the vehicle crashes
    # Limits (PX4: MPC_TILTMAX_AIR, MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP/DN, MPC_ACC_HOR_MAX,
    # MC_YAWRATE_MAX, MC_ROLLRATE_MAX/MC_PITCHRATE_MAX).
    max_tilt_deg: float = 35.0
    max_vel_xy_m_s: float = 12.0
    max_vel_up_m_s: float = 3.0
    max_vel_down_m_s: float = 1.5
    max_acc_xy_m_s2: float = 5.0
    max_yaw_rate_rad_s: float = math.radians(120.0)
    max_roll_pitch_rate_rad_s: float = math.radians(220.0)
    # Position / velocity (PX4 mc_pos_control; *_ACC gains are in m/s^2 per m/s).
    MPC_XY_P: float = 0.95
    MPC_XY_VEL_P_ACC: float = 1.8
    MPC_XY_VEL_I_ACC: float = 0.4
    MPC_XY_VEL_D_ACC: float = 0.2
    MPC_Z_P: float = 1.0
    MPC_Z_VEL_P_ACC: float = 4.0
    MPC_Z_VEL_I_ACC: float = 2.0
    MPC_Z_VEL_D_ACC: float = 0.0
    MPC_THR_MIN: float = 0.12
    MPC_THR_MAX: float = 1.0
    # Attitude (PX4 mc_att_control).
    MC_ROLL_P: float = 6.5
    MC_PITCH_P: float = 6.5
    MC_YAW_P: float = 2.8
    MC_YAW_WEIGHT: float = 0.4
    # Body rates (PX4 mc_rate_control): torque_01 = K * (P e + I int e - D w_dot) + FF w_sp.
    MC_ROLLRATE_P: float = 0.15
    MC_ROLLRATE_I: float = 0.2
    MC_ROLLRATE_D: float = 0.003
    MC_ROLLRATE_FF: float = 0.0
    MC_ROLLRATE_K: float = 1.0
    MC_PITCHRATE_P: float = 0.15
    MC_PITCHRATE_I: float = 0.2
    MC_PITCHRATE_D: float = 0.003
    MC_PITCHRATE_FF: float = 0.0
    MC_PITCHRATE_K: float = 1.0
    # PX4's default MC_YAWRATE_P 0.2 gives this airframe (about 5.3 rad/s^2 of yaw per unit
    # torque) a ~1 rad/s yaw-rate loop that rings under MC_YAW_P 2.8; 0.8 / 0.3 damp it.
    MC_YAWRATE_P: float = 0.8
    MC_YAWRATE_I: float = 0.3
    MC_YAWRATE_D: float = 0.0
    MC_YAWRATE_FF: float = 0.0
    MC_YAWRATE_K: float = 1.0
    MC_RR_INT_LIM: float = 0.3
    MC_PR_INT_LIM: float = 0.3
    MC_YR_INT_LIM: float = 0.3

    def __post_init__(self) -> None:
        positive = {
            "mass_kg": self.mass_kg,
            "motor_tau_s": self.motor_tau_s,
            "arm_length_m": self.arm_length_m,
            "max_tilt_deg": self.max_tilt_deg,
            "MC_YAW_WEIGHT": self.MC_YAW_WEIGHT,
        }
        for name, value in positive.items():
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"QuadParams.{name}: must be finite and > 0, got {value}")
        if not (math.isfinite(self.rate_hz) and self.rate_hz >= 250.0):
            raise ValueError(f"QuadParams.rate_hz: must be >= 250, got {self.rate_hz}")
        if not (math.isfinite(self.thrust_to_weight) and self.thrust_to_weight > 1.0):
            raise ValueError(
                f"QuadParams.thrust_to_weight: must be > 1 to hover, got {self.thrust_to_weight}"
            )
        if len(self.inertia_diag_kg_m2) != 3 or not all(i > 0 for i in self.inertia_diag_kg_m2):
            raise ValueError(
                f"QuadParams.inertia_diag_kg_m2: expected 3 values > 0, got {self.inertia_diag_kg_m2}"
            )
        if len(self.drag_lin_N_per_m_s) != 3 or not all(c >= 0 for c in self.drag_lin_N_per_m_s):
            raise ValueError(
                f"QuadParams.drag_lin_N_per_m_s: expected 3 values >= 0, got {self.drag_lin_N_per_m_s}"
            )
        if not 0.0 <= self.MPC_THR_MIN < self.MPC_THR_MAX <= 1.0:
            raise ValueError(
                f"QuadParams.MPC_THR_MIN/MPC_THR_MAX: need 0 <= min < max <= 1, "
                f"got {self.MPC_THR_MIN}, {self.MPC_THR_MAX}"
            )

    @property
    def dt_s(self) -> float:
        return 1.0 / self.rate_hz

    @property
    def hover_thrust_01(self) -> float:
        """Normalised collective thrust that balances gravity (PX4's MPC_THR_HOVER)."""
        return 1.0 / self.thrust_to_weight

    @property
    def motor_max_thrust_N(self) -> float:
        return self.thrust_to_weight * self.mass_kg * GRAVITY_M_S2 / 4.0


@dataclass
class VehicleState:
    """True vehicle state. ``q_ned_frd`` (w, x, y, z) rotates body FRD vectors into NED."""

    t_s: float
    p_ned_m: np.ndarray
    v_ned_m_s: np.ndarray
    a_ned_m_s2: np.ndarray
    q_ned_frd: np.ndarray
    w_frd_rad_s: np.ndarray
    on_ground: bool = True
    crashed: bool = False

    def __post_init__(self) -> None:
        self.p_ned_m = _vec3("VehicleState.p_ned_m", self.p_ned_m)
        self.v_ned_m_s = _vec3("VehicleState.v_ned_m_s", self.v_ned_m_s)
        self.a_ned_m_s2 = _vec3("VehicleState.a_ned_m_s2", self.a_ned_m_s2)
        self.w_frd_rad_s = _vec3("VehicleState.w_frd_rad_s", self.w_frd_rad_s)
        q = np.asarray(self.q_ned_frd, dtype=np.float64).reshape(-1)
        n = float(np.linalg.norm(q)) if q.shape == (4,) else 0.0
        if not (math.isfinite(n) and n > 1e-9):
            raise ValueError(
                f"VehicleState.q_ned_frd: expected a non-zero (w,x,y,z), got {self.q_ned_frd}"
            )
        self.q_ned_frd = q / n

    @property
    def R_ned_frd(self) -> np.ndarray:
        return quat_to_matrix(self.q_ned_frd)

    @property
    def euler_rad(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw), aerospace Z-Y-X."""
        return matrix_to_euler(self.R_ned_frd)

    @property
    def yaw_rad(self) -> float:
        w, x, y, z = self.q_ned_frd.tolist()
        return math.atan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))

    @classmethod
    def at_rest(cls, p_ned_m: np.ndarray, yaw_rad: float = 0.0) -> VehicleState:
        """Level, still, at ``p_ned_m``; on the ground when at or below ``z_ned = 0``."""
        p = _vec3("VehicleState.at_rest p_ned_m", p_ned_m).copy()
        on_ground = bool(p[2] >= 0.0)
        if on_ground:
            p[2] = 0.0
        h = 0.5 * float(yaw_rad)
        return cls(
            t_s=0.0,
            p_ned_m=p,
            v_ned_m_s=np.zeros(3),
            a_ned_m_s2=np.zeros(3),
            q_ned_frd=np.array([math.cos(h), 0.0, 0.0, math.sin(h)]),
            w_frd_rad_s=np.zeros(3),
            on_ground=on_ground,
        )


@dataclass
class ControlTarget:
    """PX4 trajectory_setpoint semantics: NaN components are not controlled.

    - ``mode="idle"``: disarmed, motors off.
    - ``mode="setpoint"``: per axis, a finite ``p_ned_m`` is tracked with ``v_ned_m_s``
      as velocity feed-forward; with p NaN a finite ``v_ned_m_s`` is the velocity
      target; ``a_ned_m_s2`` is acceleration feed-forward (the only command on an
      axis where p and v are NaN). ``yaw_rad`` is tracked when finite; otherwise
      ``yaw_rate_rad_s`` (when finite) is integrated into the yaw setpoint, and with
      both NaN the heading is held.
    - ``mode="rates"`` (SET_ATTITUDE_TARGET with attitude ignored): body rates
      ``w_frd_rad_s`` (NaN = 0) and collective ``thrust_01`` in [0, 1] (NaN = keep
      the last thrust).
    """

    mode: ControlMode = "idle"
    p_ned_m: np.ndarray = field(default_factory=_nan3)
    v_ned_m_s: np.ndarray = field(default_factory=_nan3)
    a_ned_m_s2: np.ndarray = field(default_factory=_nan3)
    yaw_rad: float = _NAN
    yaw_rate_rad_s: float = _NAN
    w_frd_rad_s: np.ndarray = field(default_factory=_nan3)
    thrust_01: float = _NAN

    def __post_init__(self) -> None:
        if self.mode not in CONTROL_MODES:
            raise ValueError(
                f"ControlTarget.mode: expected one of {CONTROL_MODES}, got {self.mode!r}"
            )
        self.p_ned_m = _vec3("ControlTarget.p_ned_m", self.p_ned_m)
        self.v_ned_m_s = _vec3("ControlTarget.v_ned_m_s", self.v_ned_m_s)
        self.a_ned_m_s2 = _vec3("ControlTarget.a_ned_m_s2", self.a_ned_m_s2)
        self.w_frd_rad_s = _vec3("ControlTarget.w_frd_rad_s", self.w_frd_rad_s)
        self.yaw_rad = float(self.yaw_rad)
        self.yaw_rate_rad_s = float(self.yaw_rate_rad_s)
        self.thrust_01 = float(self.thrust_01)
        for name in ("p_ned_m", "v_ned_m_s", "a_ned_m_s2", "w_frd_rad_s"):
            if np.isinf(getattr(self, name)).any():
                raise ValueError(
                    f"ControlTarget.{name}: components must be finite or NaN, got {getattr(self, name)}"
                )
        for name in ("yaw_rad", "yaw_rate_rad_s", "thrust_01"):
            if math.isinf(getattr(self, name)):
                raise ValueError(
                    f"ControlTarget.{name}: must be finite or NaN, got {getattr(self, name)}"
                )

    @classmethod
    def idle(cls) -> ControlTarget:
        return cls(mode="idle")

    @classmethod
    def hold_position(cls, p_ned_m: np.ndarray, yaw_rad: float = _NAN) -> ControlTarget:
        """Hold ``p_ned_m``; yaw NaN holds the current heading."""
        return cls(mode="setpoint", p_ned_m=p_ned_m, v_ned_m_s=np.zeros(3), yaw_rad=yaw_rad)

    @classmethod
    def velocity(
        cls, v_ned_m_s: np.ndarray, yaw_rate_rad_s: float = 0.0, yaw_rad: float = _NAN
    ) -> ControlTarget:
        """NED velocity (all three axes), with a yaw rate, or a yaw when ``yaw_rad`` is finite."""
        return cls(
            mode="setpoint", v_ned_m_s=v_ned_m_s, yaw_rad=yaw_rad, yaw_rate_rad_s=yaw_rate_rad_s
        )

    @classmethod
    def velocity_body(
        cls, v_level_frd_m_s: np.ndarray, yaw_now_rad: float, yaw_rate_rad_s: float = 0.0
    ) -> ControlTarget:
        """MAV_FRAME_BODY_NED velocity as PX4 takes it: rotated by the current yaw only, z stays down."""
        vx, vy, vz = _vec3("ControlTarget.velocity_body v_level_frd_m_s", v_level_frd_m_s).tolist()
        c, s = math.cos(yaw_now_rad), math.sin(yaw_now_rad)
        return cls.velocity(np.array([c * vx - s * vy, s * vx + c * vy, vz]), yaw_rate_rad_s)

    @classmethod
    def rates(cls, w_frd_rad_s: np.ndarray, thrust_01: float) -> ControlTarget:
        return cls(mode="rates", w_frd_rad_s=w_frd_rad_s, thrust_01=thrust_01)
