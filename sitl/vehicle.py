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

Where the parts are: the parameters, state and control target in :mod:`sitl.vehicle_state`,
the cascaded controller (steps 1-4) in :mod:`sitl.quad_control`; the rigid body (step 5)
and the tick here. This module re-exports the types callers import from it.
"""

from __future__ import annotations

import math

import numpy as np

from sitl.quad_control import _CascadedControl, _qmul
from sitl.vehicle_state import (
    _SQRT1_2,
    CONTROL_MODES,
    GRAVITY_M_S2,
    ControlMode,
    ControlTarget,
    QuadParams,
    VehicleState,
)

# Re-exported: callers import the vehicle's types from here.
__all__ = [
    "CONTROL_MODES",
    "GRAVITY_M_S2",
    "ControlMode",
    "ControlTarget",
    "QuadParams",
    "Quadrotor",
    "VehicleState",
]


class Quadrotor(_CascadedControl):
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
        self._yaw_sp = None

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
