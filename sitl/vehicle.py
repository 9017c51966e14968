"""A rigid-body quadrotor with a PX4-like cascaded controller: pure numpy, deterministic.

The world (collisions, rendering) lives elsewhere; this module is only the vehicle:

1. Setpoint (PX4 ``trajectory_setpoint`` semantics, NaN = not controlled) ->
   position P -> velocity PID with acceleration feed-forward -> acceleration
   (PX4 ``PositionControl``).
2. Acceleration -> thrust vector (tilt limited, hover-thrust scaled) -> attitude
   from the thrust vector and yaw (PX4 ``ControlMath::thrustToAttitude``).
3. Attitude P on the quaternion error with the reduced (roll/pitch first) attitude
   and ``MC_YAW_WEIGHT`` (PX4 ``AttitudeControl``) -> body rates.
4. Body-rate PID (PX4 ``RateControl``) -> normalised torques -> quad-X mixer with
   roll/pitch priority -> four motors, each a first-order lag.
5. Rigid body: thrust along body -z (FRD), gravity along +z (NED), body-axis
   linear drag, Euler's equations with the diagonal inertia, quaternion
   integration by the exponential map; ground plane at ``z_ned = 0``.

The controller sees the true state (an ideal estimator) and the true hover thrust
(what PX4's hover-thrust estimator converges to). All arithmetic is plain Python
floats in a fixed order, so two runs with the same inputs are bit-identical; the
state is handed out as fresh numpy arrays every tick.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from i2s_flight.frames import matrix_to_euler, quat_to_matrix, wrap_angle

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
        cls, v_body_frd_m_s: np.ndarray, yaw_now_rad: float, yaw_rate_rad_s: float = 0.0
    ) -> ControlTarget:
        """MAV_FRAME_BODY_NED velocity as PX4 takes it: rotated by the current yaw only, z stays down."""
        vx, vy, vz = _vec3("ControlTarget.velocity_body v_body_frd_m_s", v_body_frd_m_s).tolist()
        c, s = math.cos(yaw_now_rad), math.sin(yaw_now_rad)
        return cls.velocity(np.array([c * vx - s * vy, s * vx + c * vy, vz]), yaw_rate_rad_s)

    @classmethod
    def rates(cls, w_frd_rad_s: np.ndarray, thrust_01: float) -> ControlTarget:
        return cls(mode="rates", w_frd_rad_s=w_frd_rad_s, thrust_01=thrust_01)


def _qmul(
    aw: float, ax: float, ay: float, az: float, bw: float, bx: float, by: float, bz: float
) -> tuple[float, float, float, float]:
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def _quat_from_columns(
    x0: float,
    x1: float,
    x2: float,
    y0: float,
    y1: float,
    y2: float,
    z0: float,
    z1: float,
    z2: float,
) -> tuple[float, float, float, float]:
    """Quaternion (w >= 0) of the rotation matrix with columns x, y, z (Shepperd)."""
    tr = x0 + y1 + z2
    if tr > 0.0:
        s = 2.0 * math.sqrt(tr + 1.0)
        w, x, y, z = 0.25 * s, (y2 - z1) / s, (z0 - x2) / s, (x1 - y0) / s
    elif x0 > y1 and x0 > z2:
        s = 2.0 * math.sqrt(1.0 + x0 - y1 - z2)
        w, x, y, z = (y2 - z1) / s, 0.25 * s, (y0 + x1) / s, (z0 + x2) / s
    elif y1 > z2:
        s = 2.0 * math.sqrt(1.0 + y1 - x0 - z2)
        w, x, y, z = (z0 - x2) / s, (y0 + x1) / s, 0.25 * s, (z1 + y2) / s
    else:
        s = 2.0 * math.sqrt(1.0 + z2 - x0 - y1)
        w, x, y, z = (x1 - y0) / s, (z0 + x2) / s, (z1 + y2) / s, 0.25 * s
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    return w / n, x / n, y / n, z / n


class Quadrotor:
    """The vehicle: call :meth:`step` once per tick of ``dt_s`` with the current target."""

    def __init__(self, params: QuadParams | None = None, state: VehicleState | None = None) -> None:
        self.params = params or QuadParams()
        self.dt_s = self.params.dt_s
        self._motor_alpha = 1.0 - math.exp(-self.dt_s / self.params.motor_tau_s)
        self.state = state if state is not None else VehicleState.at_rest(np.zeros(3), 0.0)
        self.reset(self.state)

    # --- lifecycle -------------------------------------------------------------
    def reset(self, state: VehicleState) -> None:
        """Put the vehicle in ``state``; controller memory is cleared.

        In the air (not on the ground, not crashed) the motors start at hover thrust,
        so a vehicle placed at altitude does not drop while they spin up.
        """
        self.state = state
        self._t0_s = float(state.t_s)
        self._ticks = 0
        hover = self.params.hover_thrust_01 if not (state.on_ground or state.crashed) else 0.0
        self._motors = [hover, hover, hover, hover]
        self._thrust_01 = hover
        self._vel_int = [0.0, 0.0, 0.0]
        self._rate_int = [0.0, 0.0, 0.0]
        self._w_dot = [0.0, 0.0, 0.0]
        self._yaw_sp: float | None = None

    def crash(self) -> None:
        """Motors off for good: the vehicle falls and stays crashed until :meth:`reset`."""
        self._motors = [0.0, 0.0, 0.0, 0.0]
        self._thrust_01 = 0.0
        self.state.crashed = True

    @property
    def motors_01(self) -> tuple[float, float, float, float]:
        """Lagged normalised motor thrusts (PX4 quad-X order: FR, RL, FL, RR)."""
        m = self._motors
        return m[0], m[1], m[2], m[3]

    # --- one tick ------------------------------------------------------------------
    def step(self, target: ControlTarget) -> None:
        """One controller + physics tick of ``dt_s``."""
        prm = self.params
        dt = self.dt_s
        st = self.state
        px, py, pz = st.p_ned_m.tolist()
        vx, vy, vz = st.v_ned_m_s.tolist()
        qw, qx, qy, qz = st.q_ned_frd.tolist()
        wx, wy, wz = st.w_frd_rad_s.tolist()
        on_ground = st.on_ground
        crashed = st.crashed

        # Attitude matrix R_ned_frd.
        r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
        r01 = 2.0 * (qx * qy - qw * qz)
        r02 = 2.0 * (qx * qz + qw * qy)
        r10 = 2.0 * (qx * qy + qw * qz)
        r11 = 1.0 - 2.0 * (qx * qx + qz * qz)
        r12 = 2.0 * (qy * qz - qw * qx)
        r20 = 2.0 * (qx * qz - qw * qy)
        r21 = 2.0 * (qy * qz + qw * qx)
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)

        # 1-4. Controller -> motor commands.
        mode = target.mode
        if crashed or mode == "idle":
            cmd = (0.0, 0.0, 0.0, 0.0)
            self._vel_int = [0.0, 0.0, 0.0]
            self._rate_int = [0.0, 0.0, 0.0]
            self._yaw_sp = None
            self._thrust_01 = 0.0
        else:
            if mode == "setpoint":
                rate_sp, thrust = self._setpoint_control(
                    target, px, py, pz, vx, vy, vz, st, qw, qx, qy, qz, r00, r10, r20, r21, r22
                )
            else:
                self._yaw_sp = None
                self._vel_int = [0.0, 0.0, 0.0]
                lim_rp, lim_y = prm.max_roll_pitch_rate_rad_s, prm.max_yaw_rate_rad_s
                rx, ry, rz = target.w_frd_rad_s.tolist()
                rate_sp = (
                    min(max(rx if rx == rx else 0.0, -lim_rp), lim_rp),
                    min(max(ry if ry == ry else 0.0, -lim_rp), lim_rp),
                    min(max(rz if rz == rz else 0.0, -lim_y), lim_y),
                )
                t01 = target.thrust_01
                thrust = min(max(t01, 0.0), 1.0) if t01 == t01 else self._thrust_01
            self._thrust_01 = thrust
            ur, up, uy = self._rate_control(rate_sp, wx, wy, wz, on_ground)
            cmd = self._mix(thrust, ur, up, uy)

        # 4b. Motor lag (crash() already zeroed the motors).
        m = self._motors
        if crashed:
            m0 = m1 = m2 = m3 = 0.0
        else:
            al = self._motor_alpha
            m0 = m[0] + al * (cmd[0] - m[0])
            m1 = m[1] + al * (cmd[1] - m[1])
            m2 = m[2] + al * (cmd[2] - m[2])
            m3 = m[3] + al * (cmd[3] - m[3])
        self._motors = [m0, m1, m2, m3]

        # 5. Forces and torques from the motors (FR, RL, FL, RR; CCW = +yaw torque in FRD).
        tmax = prm.motor_max_thrust_N
        t0, t1, t2, t3 = tmax * m0, tmax * m1, tmax * m2, tmax * m3
        thrust_N = t0 + t1 + t2 + t3
        lever = prm.arm_length_m * _SQRT1_2
        tau_x = lever * (-t0 + t1 + t2 - t3)  # -sum(y_i T_i)
        tau_y = lever * (t0 - t1 + t2 - t3)  # +sum(x_i T_i)
        tau_z = prm.yaw_moment_coeff_m * (t0 + t1 - t2 - t3)

        # Translational: thrust along body -z, linear drag on body axes, gravity down.
        mass = prm.mass_kg
        cdx, cdy, cdz = prm.drag_lin_N_per_m_s
        vbx = r00 * vx + r10 * vy + r20 * vz
        vby = r01 * vx + r11 * vy + r21 * vz
        vbz = r02 * vx + r12 * vy + r22 * vz
        fbx = -cdx * vbx
        fby = -cdy * vby
        fbz = -cdz * vbz - thrust_N
        ax = (r00 * fbx + r01 * fby + r02 * fbz) / mass
        ay = (r10 * fbx + r11 * fby + r12 * fbz) / mass
        az = (r20 * fbx + r21 * fby + r22 * fbz) / mass + GRAVITY_M_S2

        # Rotational: I w_dot = tau - w x (I w).
        ixx, iyy, izz = prm.inertia_diag_kg_m2
        wdx = (tau_x - (wy * izz * wz - wz * iyy * wy)) / ixx
        wdy = (tau_y - (wz * ixx * wx - wx * izz * wz)) / iyy
        wdz = (tau_z - (wx * iyy * wy - wy * ixx * wx)) / izz

        # Semi-implicit Euler; the attitude by the exponential map of the new rate.
        nwx, nwy, nwz = wx + wdx * dt, wy + wdy * dt, wz + wdz * dt
        nvx, nvy, nvz = vx + ax * dt, vy + ay * dt, vz + az * dt
        npx, npy, npz = px + nvx * dt, py + nvy * dt, pz + nvz * dt
        wn = math.sqrt(nwx * nwx + nwy * nwy + nwz * nwz)
        half = 0.5 * wn * dt
        if wn > 1e-12:
            sk = math.sin(half) / wn
            dqw, dqx, dqy, dqz = math.cos(half), nwx * sk, nwy * sk, nwz * sk
            qw, qx, qy, qz = _qmul(qw, qx, qy, qz, dqw, dqx, dqy, dqz)
        qn = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw / qn, qx / qn, qy / qn, qz / qn
        self._w_dot = [wdx, wdy, wdz]

        # Ground plane at z_ned = 0: at/below it and not climbing -> resting, level.
        if npz >= 0.0 and nvz >= 0.0:
            if not on_ground and nvz > prm.crash_speed_m_s:
                crashed = True
                self._motors = [0.0, 0.0, 0.0, 0.0]
                self._thrust_01 = 0.0
            on_ground = True
            npz = 0.0
            nvx = nvy = nvz = 0.0
            ax = ay = az = 0.0
            nwx = nwy = nwz = 0.0
            self._w_dot = [0.0, 0.0, 0.0]
            yaw = math.atan2(2.0 * (qx * qy + qw * qz), 1.0 - 2.0 * (qy * qy + qz * qz))
            qw, qx, qy, qz = math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)
        else:
            on_ground = False

        # Built aside and published in one assignment: other threads (the endpoint, tests)
        # read ``state`` while the sim thread ticks, and must never see a half-made one.
        ns = VehicleState.__new__(VehicleState)
        self._ticks += 1
        ns.t_s = self._t0_s + self._ticks * dt
        ns.p_ned_m = np.array((npx, npy, npz))
        ns.v_ned_m_s = np.array((nvx, nvy, nvz))
        ns.a_ned_m_s2 = np.array((ax, ay, az))
        ns.q_ned_frd = np.array((qw, qx, qy, qz))
        ns.w_frd_rad_s = np.array((nwx, nwy, nwz))
        ns.on_ground = on_ground
        ns.crashed = crashed
        self.state = ns

    # --- controller stages -------------------------------------------------------------
    def _setpoint_control(
        self,
        target: ControlTarget,
        px: float,
        py: float,
        pz: float,
        vx: float,
        vy: float,
        vz: float,
        st: VehicleState,
        qw: float,
        qx: float,
        qy: float,
        qz: float,
        r00: float,
        r10: float,
        r20: float,
        r21: float,
        r22: float,
    ) -> tuple[tuple[float, float, float], float]:
        """Position -> velocity -> acceleration -> thrust vector -> attitude -> rate setpoint."""
        prm = self.params
        dt = self.dt_s
        g = GRAVITY_M_S2
        hover = prm.hover_thrust_01
        on_ground = st.on_ground
        tpx, tpy, tpz = target.p_ned_m.tolist()
        tvx, tvy, tvz = target.v_ned_m_s.tolist()
        tax, tay, taz = target.a_ned_m_s2.tolist()

        # 1. Position P (+ velocity feed-forward) -> velocity setpoint, NaN = no velocity control.
        kp_xy, kp_z = prm.MPC_XY_P, prm.MPC_Z_P
        vsx = kp_xy * (tpx - px) + (tvx if tvx == tvx else 0.0) if tpx == tpx else tvx
        vsy = kp_xy * (tpy - py) + (tvy if tvy == tvy else 0.0) if tpy == tpy else tvy
        vsz = kp_z * (tpz - pz) + (tvz if tvz == tvz else 0.0) if tpz == tpz else tvz
        has_vx, has_vy, has_vz = vsx == vsx, vsy == vsy, vsz == vsz
        if has_vx and has_vy:
            n = math.sqrt(vsx * vsx + vsy * vsy)
            if n > prm.max_vel_xy_m_s:
                k = prm.max_vel_xy_m_s / n
                vsx, vsy = vsx * k, vsy * k
        else:
            lim = prm.max_vel_xy_m_s
            vsx = min(max(vsx, -lim), lim) if has_vx else vsx
            vsy = min(max(vsy, -lim), lim) if has_vy else vsy
        if has_vz:
            vsz = min(max(vsz, -prm.max_vel_up_m_s), prm.max_vel_down_m_s)

        # 2. Velocity PID (D on the measured acceleration) + acceleration feed-forward.
        vi = self._vel_int
        axm, aym, azm = st.a_ned_m_s2.tolist()
        kv_xy, ki_xy, kd_xy = prm.MPC_XY_VEL_P_ACC, prm.MPC_XY_VEL_I_ACC, prm.MPC_XY_VEL_D_ACC
        kv_z, ki_z, kd_z = prm.MPC_Z_VEL_P_ACC, prm.MPC_Z_VEL_I_ACC, prm.MPC_Z_VEL_D_ACC
        ex = vsx - vx if has_vx else 0.0
        ey = vsy - vy if has_vy else 0.0
        ez = vsz - vz if has_vz else 0.0
        asx = (kv_xy * ex + vi[0] - kd_xy * axm if has_vx else 0.0) + (tax if tax == tax else 0.0)
        asy = (kv_xy * ey + vi[1] - kd_xy * aym if has_vy else 0.0) + (tay if tay == tay else 0.0)
        asz = (kv_z * ez + vi[2] - kd_z * azm if has_vz else 0.0) + (taz if taz == taz else 0.0)
        # Horizontal acceleration limit (MPC_ACC_HOR_MAX).
        axy = math.sqrt(asx * asx + asy * asy)
        if axy > prm.max_acc_xy_m_s2:
            k = prm.max_acc_xy_m_s2 / axy
            alx, aly = asx * k, asy * k
        else:
            alx, aly = asx, asy

        # 3. Acceleration -> thrust vector (PX4 _accelerationControl), tilt limited.
        bzx, bzy, bzz = -alx, -aly, g
        n = math.sqrt(bzx * bzx + bzy * bzy + bzz * bzz)
        bzx, bzy, bzz = bzx / n, bzy / n, bzz / n
        max_tilt = math.radians(prm.max_tilt_deg)
        if bzz < math.cos(max_tilt):
            rej = math.sqrt(bzx * bzx + bzy * bzy)
            s = math.sin(max_tilt) / rej
            bzx, bzy, bzz = bzx * s, bzy * s, math.cos(max_tilt)
        coll = (asz * (hover / g) - hover) / bzz
        coll = min(coll, -prm.MPC_THR_MIN)
        thx, thy, thz = bzx * coll, bzy * coll, bzz * coll
        thr_max = prm.MPC_THR_MAX
        thz = max(thz, -thr_max)
        txy_max2 = thr_max * thr_max - thz * thz
        txy_max = math.sqrt(txy_max2) if txy_max2 > 0.0 else 0.0
        txy = math.sqrt(thx * thx + thy * thy)
        if txy > txy_max:
            k = txy_max / txy
            thx, thy = thx * k, thy * k

        # Integrators: PX4 anti-windup, frozen on the ground.
        if not on_ground:
            if (thz >= -prm.MPC_THR_MIN and ez >= 0.0) or (thz <= -thr_max and ez <= 0.0):
                ez = 0.0
            kg = g / hover
            apx, apy = thx * kg, thy * kg
            if asx * asx + asy * asy > apx * apx + apy * apy:
                arw = 2.0 / kv_xy
                ex -= arw * (asx - apx)
                ey -= arw * (asy - apy)
            iz = vi[2] + ez * ki_z * dt
            iz = min(max(iz, -g), g)
            self._vel_int = [vi[0] + ex * ki_xy * dt, vi[1] + ey * ki_xy * dt, iz]

        # Yaw setpoint: absolute yaw, else integrated yaw rate, else hold.
        yaw_now = math.atan2(r10, 1.0 - 2.0 * (qy * qy + qz * qz))
        yaw_sp = self._yaw_sp if self._yaw_sp is not None else yaw_now
        tyaw, trate = target.yaw_rad, target.yaw_rate_rad_s
        lim_y = prm.max_yaw_rate_rad_s
        yawspeed = min(max(trate, -lim_y), lim_y) if trate == trate else 0.0
        if tyaw == tyaw:
            yaw_sp = tyaw
        elif on_ground:
            yaw_sp = yaw_now
        else:
            yaw_sp = wrap_angle(yaw_sp + yawspeed * dt)
        self._yaw_sp = yaw_sp
        if on_ground:
            yawspeed = 0.0

        # Attitude setpoint from the thrust vector and yaw (PX4 bodyzToAttitude).
        tn = math.sqrt(thx * thx + thy * thy + thz * thz)
        if tn > 1e-9:
            zx, zy, zz = -thx / tn, -thy / tn, -thz / tn
        else:  # zero thrust (MPC_THR_MIN = 0): keep the acceleration's direction
            zx, zy, zz = bzx, bzy, bzz
        ycx, ycy = -math.sin(yaw_sp), math.cos(yaw_sp)
        xx, xy, xz = ycy * zz, -ycx * zz, ycx * zy - ycy * zx  # y_C x body_z
        if zz < 0.0:
            xx, xy, xz = -xx, -xy, -xz
        n = math.sqrt(xx * xx + xy * xy + xz * xz)
        xx, xy, xz = xx / n, xy / n, xz / n
        yx, yy, yz = zy * xz - zz * xy, zz * xx - zx * xz, zx * xy - zy * xx
        dw, dx, dy, dz = _quat_from_columns(xx, xy, xz, yx, yy, yz, zx, zy, zz)

        rate_sp = self._attitude_control(
            qw, qx, qy, qz, r20, r21, r22, dw, dx, dy, dz, zx, zy, zz, yawspeed
        )
        return rate_sp, tn

    def _attitude_control(
        self,
        qw: float,
        qx: float,
        qy: float,
        qz: float,
        r20: float,
        r21: float,
        r22: float,
        dw: float,
        dx: float,
        dy: float,
        dz: float,
        ezdx: float,
        ezdy: float,
        ezdz: float,
        yawspeed: float,
    ) -> tuple[float, float, float]:
        """PX4 AttitudeControl::update: reduced attitude first, yaw by MC_YAW_WEIGHT."""
        prm = self.params
        yw = prm.MC_YAW_WEIGHT
        # Current body z in NED.
        ezx = 2.0 * (qx * qz + qw * qy)
        ezy = 2.0 * (qy * qz - qw * qx)
        ezz = 1.0 - 2.0 * (qx * qx + qy * qy)
        # Shortest rotation from e_z to e_z_d (world frame).
        cx, cy, cz = ezy * ezdz - ezz * ezdy, ezz * ezdx - ezx * ezdz, ezx * ezdy - ezy * ezdx
        dot = ezx * ezdx + ezy * ezdy + ezz * ezdz
        if math.sqrt(cx * cx + cy * cy + cz * cz) < 1e-5 and dot < 0.0:
            rw, rx, ry, rz = dw, dx, dy, dz  # antiparallel: full attitude control
        else:
            rw = dot + 1.0
            n = math.sqrt(rw * rw + cx * cx + cy * cy + cz * cz)
            rw, rx, ry, rz = _qmul(rw / n, cx / n, cy / n, cz / n, qw, qx, qy, qz)
        # q_mix = qd_red^-1 * qd, then keep only MC_YAW_WEIGHT of its yaw.
        mw, _mx, _my, mz = _qmul(rw, -rx, -ry, -rz, dw, dx, dy, dz)
        if mw < 0.0:
            mw, mz = -mw, -mz
        mw = min(max(mw, -1.0), 1.0)
        mz = min(max(mz, -1.0), 1.0)
        fw, fx, fy, fz = _qmul(
            rw, rx, ry, rz, math.cos(yw * math.acos(mw)), 0.0, 0.0, math.sin(yw * math.asin(mz))
        )
        # Error quaternion q^-1 * qd -> 2 * imag (canonical).
        ew, ex, ey, ez = _qmul(qw, -qx, -qy, -qz, fw, fx, fy, fz)
        if ew < 0.0:
            ex, ey, ez = -ex, -ey, -ez
        sx = 2.0 * ex * prm.MC_ROLL_P + r20 * yawspeed
        sy = 2.0 * ey * prm.MC_PITCH_P + r21 * yawspeed
        sz = 2.0 * ez * (prm.MC_YAW_P / yw) + r22 * yawspeed
        lim_rp, lim_y = prm.max_roll_pitch_rate_rad_s, prm.max_yaw_rate_rad_s
        return (
            min(max(sx, -lim_rp), lim_rp),
            min(max(sy, -lim_rp), lim_rp),
            min(max(sz, -lim_y), lim_y),
        )

    def _rate_control(
        self, rate_sp: tuple[float, float, float], wx: float, wy: float, wz: float, landed: bool
    ) -> tuple[float, float, float]:
        """PX4 RateControl::update: normalised torques in [-1, 1]; no integration when landed."""
        prm = self.params
        sx, sy, sz = rate_sp
        ex, ey, ez = sx - wx, sy - wy, sz - wz
        ri = self._rate_int
        wd = self._w_dot
        ur = (
            prm.MC_ROLLRATE_K * (prm.MC_ROLLRATE_P * ex + ri[0] - prm.MC_ROLLRATE_D * wd[0])
            + prm.MC_ROLLRATE_FF * sx
        )
        up = (
            prm.MC_PITCHRATE_K * (prm.MC_PITCHRATE_P * ey + ri[1] - prm.MC_PITCHRATE_D * wd[1])
            + prm.MC_PITCHRATE_FF * sy
        )
        uy = (
            prm.MC_YAWRATE_K * (prm.MC_YAWRATE_P * ez + ri[2] - prm.MC_YAWRATE_D * wd[2])
            + prm.MC_YAWRATE_FF * sz
        )
        if landed:
            self._rate_int = [0.0, 0.0, 0.0]
        else:
            dt = self.dt_s
            lim = 1.0 / math.radians(400.0)
            fr = max(0.0, 1.0 - (ex * lim) ** 2)
            fp = max(0.0, 1.0 - (ey * lim) ** 2)
            fy = max(0.0, 1.0 - (ez * lim) ** 2)
            lr, lp, ly = prm.MC_RR_INT_LIM, prm.MC_PR_INT_LIM, prm.MC_YR_INT_LIM
            self._rate_int = [
                min(max(ri[0] + fr * prm.MC_ROLLRATE_K * prm.MC_ROLLRATE_I * ex * dt, -lr), lr),
                min(max(ri[1] + fp * prm.MC_PITCHRATE_K * prm.MC_PITCHRATE_I * ey * dt, -lp), lp),
                min(max(ri[2] + fy * prm.MC_YAWRATE_K * prm.MC_YAWRATE_I * ez * dt, -ly), ly),
            ]
        return min(max(ur, -1.0), 1.0), min(max(up, -1.0), 1.0), min(max(uy, -1.0), 1.0)

    @staticmethod
    def _mix(c: float, ur: float, up: float, uy: float) -> tuple[float, float, float, float]:
        """Quad-X mixer (FR, RL, FL, RR) with roll/pitch priority over thrust, then yaw."""
        # Roll/pitch: FR and RR on the right, FR and FL in front.
        a0 = 0.5 * (-ur + up)
        a1 = 0.5 * (ur - up)
        a2 = 0.5 * (ur + up)
        a3 = 0.5 * (-ur - up)
        lo = min(a0, a1, a2, a3)
        hi = max(a0, a1, a2, a3)
        if hi - lo > 1.0:
            k = 1.0 / (hi - lo)
            a0, a1, a2, a3, lo, hi = a0 * k, a1 * k, a2 * k, a3 * k, lo * k, hi * k
        if c + hi > 1.0:
            c = 1.0 - hi
        elif c + lo < 0.0:
            c = -lo
        m0, m1, m2, m3 = c + a0, c + a1, c + a2, c + a3
        # Yaw (FR, RL spin CCW: +yaw torque), scaled down to fit what is left.
        y = 0.5 * uy
        if y != 0.0:
            room = min(1.0 - m0, 1.0 - m1, m2, m3) if y > 0.0 else min(m0, m1, 1.0 - m2, 1.0 - m3)
            ay = abs(y)
            if ay > room:
                y = math.copysign(max(room, 0.0), y)
            m0, m1, m2, m3 = m0 + y, m1 + y, m2 - y, m3 - y
        return (
            min(max(m0, 0.0), 1.0),
            min(max(m1, 0.0), 1.0),
            min(max(m2, 0.0), 1.0),
            min(max(m3, 0.0), 1.0),
        )
