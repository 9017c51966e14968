"""The PX4-like cascaded controller of :class:`sitl.vehicle.Quadrotor`: setpoint ->
acceleration -> attitude -> body rates -> torques -> the quad-X mixer. Plain Python floats
in a fixed order (bit-identical runs), like the rigid body it drives."""

from __future__ import annotations

import math

from i2s_flight.frames import wrap_angle
from sitl.vehicle_state import GRAVITY_M_S2, ControlTarget, QuadParams, VehicleState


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


class _CascadedControl:
    """The controller stages; :class:`~sitl.vehicle.Quadrotor` holds the memory they use
    (integrators, the yaw setpoint, the filtered angular acceleration)."""

    params: QuadParams
    dt_s: float
    _vel_int: list[float]
    _rate_int: list[float]
    _w_dot: list[float]
    _yaw_sp: float | None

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
