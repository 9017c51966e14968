"""The endpoint's offboard setpoints: SET_POSITION_TARGET_LOCAL_NED and SET_ATTITUDE_TARGET
checked as the dialect checks them (frames, type-mask rules, finite and sane values),
rotated into NED and handed to the commander; a refused one is counted and explained
(each reason at most every 5 s of wall time).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as _common

from sitl.commander import Severity
from sitl.dialects import SetpointFrame
from sitl.mavlink_core import EndpointCore
from sitl.mavlink_link import Addr, Link
from sitl.vehicle import ControlTarget, VehicleState

SETPOINT_LIMIT = 1.0e5  # |position| m, |velocity| m/s, |acceleration| m/s^2 beyond this: rejected

# type_mask bits of SET_POSITION_TARGET_LOCAL_NED / SET_ATTITUDE_TARGET (set = ignore),
# from pymavlink's POSITION_TARGET_TYPEMASK / ATTITUDE_TARGET_TYPEMASK.
POS_BITS = (
    _common.POSITION_TARGET_TYPEMASK_X_IGNORE
    | _common.POSITION_TARGET_TYPEMASK_Y_IGNORE
    | _common.POSITION_TARGET_TYPEMASK_Z_IGNORE
)
VEL_BITS = (
    _common.POSITION_TARGET_TYPEMASK_VX_IGNORE
    | _common.POSITION_TARGET_TYPEMASK_VY_IGNORE
    | _common.POSITION_TARGET_TYPEMASK_VZ_IGNORE
)
ACC_BITS = (
    _common.POSITION_TARGET_TYPEMASK_AX_IGNORE
    | _common.POSITION_TARGET_TYPEMASK_AY_IGNORE
    | _common.POSITION_TARGET_TYPEMASK_AZ_IGNORE
)
FORCE_SET = _common.POSITION_TARGET_TYPEMASK_FORCE_SET
YAW_IGNORE = _common.POSITION_TARGET_TYPEMASK_YAW_IGNORE
YAW_RATE_IGNORE = _common.POSITION_TARGET_TYPEMASK_YAW_RATE_IGNORE
ATT_ROLL_RATE_IGNORE = _common.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
ATT_PITCH_RATE_IGNORE = _common.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
ATT_YAW_RATE_IGNORE = _common.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE
ATT_THROTTLE_IGNORE = _common.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
ATT_ATTITUDE_IGNORE = _common.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE


class SetpointsMixin(EndpointCore):
    """Offboard setpoint handlers of :class:`~sitl.mavlink_px4.MavlinkEndpoint`."""

    def _reject_setpoint(self, key: str, why: str) -> None:
        """Count a refused setpoint; say why (each reason at most every 5 s of wall time)."""
        self.stats["setpoints_rejected"] += 1
        self.stats[f"setpoints_rejected_{key}"] += 1
        if self._wall_s - self._said_wall_s.get(key, -math.inf) >= 5.0:
            self._said_wall_s[key] = self._wall_s
            self.send_status_text(Severity.WARNING, f"Setpoint rejected: {why}")

    def _on_set_position_target_local_ned(self, link: Link, addr: Addr, m: Any) -> None:
        if not self._for_us(m):
            return
        d = self.dialect
        frame = d.frames.get(m.coordinate_frame)
        if frame is None:
            self._reject_setpoint("frame", f"frame {m.coordinate_frame} unsupported")
            return
        mask = int(m.type_mask)
        if mask & FORCE_SET:
            self._reject_setpoint("force", "force not supported")
            return
        pos, vel, acc = mask & POS_BITS, (mask & VEL_BITS) >> 3, (mask & ACC_BITS) >> 6
        if d.velocity_all_or_nothing and vel not in (0, 7):
            self._reject_setpoint("mask", f"partial velocity mask {mask:#x}")
            return
        if d.mask_group_any_bit:
            pos, vel, acc = (7 if pos else 0), (7 if vel else 0), (7 if acc else 0)
        if pos == vel == acc == 7:
            self._reject_setpoint("mask", f"nothing used in mask {mask:#x}")
            return
        p = _masked((m.x, m.y, m.z), pos)
        v = _masked((m.vx, m.vy, m.vz), vel)
        a = _masked((m.afx, m.afy, m.afz), acc)
        for vec, bits in ((p, pos), (v, vel), (a, acc)):
            used = [(bits >> i) & 1 == 0 for i in range(3)]
            if not np.all(np.abs(vec[used]) <= SETPOINT_LIMIT):  # also false for NaN
                self._reject_setpoint("value", "non-finite or absurd value")
                return
        yaw = math.nan if mask & YAW_IGNORE else float(m.yaw)
        yaw_rate = math.nan if mask & YAW_RATE_IGNORE else float(m.yaw_rate)
        if (not mask & YAW_IGNORE and not math.isfinite(yaw)) or (
            not mask & YAW_RATE_IGNORE and not math.isfinite(yaw_rate)
        ):
            self._reject_setpoint("value", "non-finite yaw")
            return
        target = _to_ned(frame, p, v, a, yaw, yaw_rate, self._st)
        self.stats["setpoints"] += 1
        self.commander.offboard_setpoint(self._t_s, target)

    def _on_set_attitude_target(self, link: Link, addr: Addr, m: Any) -> None:
        if not self._for_us(m):
            return
        mask = int(m.type_mask)
        thrust = math.nan if mask & ATT_THROTTLE_IGNORE else float(m.thrust)
        w = np.array(
            [
                math.nan if mask & ATT_ROLL_RATE_IGNORE else m.body_roll_rate,
                math.nan if mask & ATT_PITCH_RATE_IGNORE else m.body_pitch_rate,
                math.nan if mask & ATT_YAW_RATE_IGNORE else m.body_yaw_rate,
            ],
            dtype=np.float64,
        )
        # NaN marks an ignored rate: a used one that is NaN (or inf) is refused, not taken as 0.
        used = [
            not mask & b for b in (ATT_ROLL_RATE_IGNORE, ATT_PITCH_RATE_IGNORE, ATT_YAW_RATE_IGNORE)
        ]
        thrust_ok = bool(mask & ATT_THROTTLE_IGNORE) or 0.0 <= thrust <= 1.0
        if not thrust_ok or not np.all(np.isfinite(w[used])):
            self._reject_setpoint("attitude", "attitude thrust/rates invalid")
            return
        if mask & ATT_ATTITUDE_IGNORE:
            self.stats["setpoints"] += 1
            self.commander.offboard_setpoint(self._t_s, ControlTarget.rates(w, thrust))
            return
        q = np.array(m.q, dtype=np.float64)
        if not (np.all(np.isfinite(q)) and np.linalg.norm(q) > 0.5):
            self._reject_setpoint("attitude", "attitude quaternion invalid")
            return
        self.stats["setpoints"] += 1  # counted once accepted (a bad q was counted both ways)
        self.commander.offboard_attitude(self._t_s, q, thrust, np.nan_to_num(w))


def _masked(values: tuple[float, float, float], ignore_bits: int) -> np.ndarray:
    return np.array([math.nan if (ignore_bits >> i) & 1 else float(values[i]) for i in range(3)])


def _to_ned(
    frame: SetpointFrame,
    p: np.ndarray,
    v: np.ndarray,
    a: np.ndarray,
    yaw: float,
    yaw_rate: float,
    st: VehicleState,
) -> ControlTarget:
    """Rotate body-frame fields by the current yaw only (z stays down) and add offsets."""
    yaw_now = st.yaw_rad
    c, s = math.cos(yaw_now), math.sin(yaw_now)

    def rot(x: np.ndarray) -> np.ndarray:
        return np.array([c * x[0] - s * x[1], s * x[0] + c * x[1], x[2]])

    if frame.rotate_by_yaw:
        v, a = rot(v), rot(a)
        if frame.position_offset:
            p = rot(p)
    if frame.position_offset:
        p = p + st.p_ned_m
    if frame.yaw_relative and math.isfinite(yaw):
        yaw = yaw + yaw_now
    if math.isfinite(yaw):
        yaw = math.remainder(yaw, 2.0 * math.pi)
    return ControlTarget(
        mode="setpoint", p_ned_m=p, v_ned_m_s=v, a_ned_m_s2=a, yaw_rad=yaw, yaw_rate_rad_s=yaw_rate
    )
