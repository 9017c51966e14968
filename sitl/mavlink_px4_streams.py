"""PX4's streams per port, and the builders of the messages only PX4's set has.

PX4 SITL starts its offboard link (14580 -> 14540) in mavlink mode ``onboard`` and its
GCS link (18570 -> 14550) in mode ``normal`` with nine streams raised by
``px4-rc.mavlink`` (LOCAL_POSITION_NED, GLOBAL_POSITION_INT, ATTITUDE,
ATTITUDE_QUATERNION, POSITION_TARGET_LOCAL_NED and three others to 50 Hz). The rates
below are ``streams_mode_onboard`` / ``streams_mode_normal`` of ``mavlink_main.cpp``
(PX4 v1.18) with those overrides, for every message the shim can fill from its own
state. A real PX4 sends a stream only while its topic has data: the real SIH sent 31
message types on 14540 and 27 on 14550.

Left out, because the shim has no such part or cannot fill the message honestly:
ATTITUDE_TARGET and SERVO_OUTPUT_RAW_0 (the controller's attitude setpoint and motor
outputs live inside the vehicle model, not at the endpoint); ESTIMATOR_STATUS (the
estimator's test ratios); CURRENT_MODE, AVAILABLE_MODES, LINK_NODE_STATUS (not in
pymavlink's common dialect, so no client here could read them); NAV_CONTROLLER_OUTPUT,
POSITION_TARGET_GLOBAL_INT, TIME_ESTIMATE_TO_TARGET (navigator state); WIND_COV;
RC_CHANNELS (no RC); and the sensors and payloads SIH has none of (DISTANCE_SENSOR,
OPTICAL_FLOW_RAD, ADSB_VEHICLE, ESC_*, GIMBAL_*, MOUNT_ORIENTATION, GPS2_RAW, ...).
GPS_RAW_INT is "unlimited" (each fix) on the onboard link: the shim sends 10 Hz.

The strict shim only (``Realism.px4_stream_sets``): about three times the messages of the
shim's light set, which ``--ideal`` keeps for protocol tests.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as _common

from sitl.mavlink_core import EndpointCore
from sitl.mavlink_link import Addr, Link
from sitl.mavlink_telemetry import GRAVITY_M_S2

PX4_ONBOARD_HZ: Mapping[str, float] = {
    "TIMESYNC": 10.0,
    "HIGHRES_IMU": 50.0,
    "LOCAL_POSITION_NED": 30.0,
    "ATTITUDE": 100.0,
    "ALTITUDE": 10.0,
    "ODOMETRY": 30.0,
    "ATTITUDE_QUATERNION": 50.0,
    "BATTERY_STATUS": 0.5,
    "EXTENDED_SYS_STATE": 5.0,
    "GLOBAL_POSITION_INT": 50.0,
    "GPS_GLOBAL_ORIGIN": 1.0,
    "GPS_RAW_INT": 10.0,
    "HOME_POSITION": 0.5,
    "PING": 1.0,
    "POSITION_TARGET_LOCAL_NED": 10.0,
    "SCALED_PRESSURE": 1.0,
    "SYS_STATUS": 5.0,
    "SYSTEM_TIME": 1.0,
    "VFR_HUD": 10.0,
    "VIBRATION": 0.5,
}
PX4_GCS_HZ: Mapping[str, float] = {
    "ALTITUDE": 1.0,
    "ATTITUDE": 50.0,  # px4-rc.mavlink
    "ATTITUDE_QUATERNION": 50.0,  # px4-rc.mavlink
    "BATTERY_STATUS": 0.5,
    "EXTENDED_SYS_STATE": 1.0,
    "GLOBAL_POSITION_INT": 50.0,  # px4-rc.mavlink
    "GPS_GLOBAL_ORIGIN": 1.0,
    "GPS_RAW_INT": 5.0,
    "HOME_POSITION": 0.5,
    "LOCAL_POSITION_NED": 50.0,  # px4-rc.mavlink
    "PING": 0.1,
    "POSITION_TARGET_LOCAL_NED": 50.0,  # px4-rc.mavlink
    "SCALED_PRESSURE": 1.0,
    "SYS_STATUS": 1.0,
    "VFR_HUD": 4.0,
    "VIBRATION": 0.1,
}

# The earth's field near PX4 SITL's home (Zurich), gauss, NED (WMM, rounded).
MAG_NED_GAUSS = np.array([0.216, 0.017, 0.425])
SEA_LEVEL_HPA = 1013.25
# HIGHRES_IMU.fields_updated: accel, gyro, mag (bits 0-8), abs/diff pressure, altitude,
# temperature (bits 9-12).
HIGHRES_FIELDS = 0x1FFF
# POSITION_TARGET_TYPEMASK ignore bits per group.
_IGNORE_POS, _IGNORE_VEL, _IGNORE_ACC = 0x007, 0x038, 0x1C0
_IGNORE_YAW, _IGNORE_YAW_RATE = 0x400, 0x800


def isa_pressure_hpa(alt_amsl_m: float) -> float:
    """The ICAO standard atmosphere's static pressure at an altitude (troposphere)."""
    return SEA_LEVEL_HPA * (1.0 - 2.25577e-5 * alt_amsl_m) ** 5.25588


def isa_temperature_c(alt_amsl_m: float) -> float:
    return 15.0 - 0.0065 * alt_amsl_m


class Px4StreamsMixin(EndpointCore):
    """Builders of the messages only PX4's stream set has (``_px4_builders`` lists them)."""

    _ping_seq: int

    def _px4_builders(self) -> dict[int, Callable[[], Any]]:
        m = self._m
        return {
            m.MAVLINK_MSG_ID_TIMESYNC: self._timesync,
            m.MAVLINK_MSG_ID_HIGHRES_IMU: self._highres_imu,
            m.MAVLINK_MSG_ID_ALTITUDE: self._altitude,
            m.MAVLINK_MSG_ID_ODOMETRY: self._odometry,
            m.MAVLINK_MSG_ID_GPS_GLOBAL_ORIGIN: self._gps_global_origin,
            m.MAVLINK_MSG_ID_PING: self._ping_request,
            m.MAVLINK_MSG_ID_POSITION_TARGET_LOCAL_NED: self._position_target_local_ned,
            m.MAVLINK_MSG_ID_SCALED_PRESSURE: self._scaled_pressure,
            m.MAVLINK_MSG_ID_VIBRATION: self._vibration,
        }

    def _time_us(self) -> int:
        return int(self._t_s * 1e6)

    def _timesync(self) -> Any:
        """PX4's time-sync request (tc1 0, ts1 our time in ns); clients answer it."""
        return self.mav.timesync_encode(0, int(self._t_s * 1e9))

    def _on_timesync(self, link: Link, addr: Addr, m: Any) -> None:
        """Answer a client's request as PX4's Timesync does: tc1 our time, ts1 theirs."""
        if m.tc1 == 0:
            self._send(link, self.mav.timesync_encode(int(self._t_s * 1e9), m.ts1), addr)

    def _highres_imu(self) -> Any:
        st = self._st
        R_frd_ned = st.R_ned_frd.T
        f = R_frd_ned @ (st.a_ned_m_s2 - np.array([0.0, 0.0, GRAVITY_M_S2]))  # specific force
        w = st.w_frd_rad_s
        mag = R_frd_ned @ MAG_NED_GAUSS
        alt = self.geo.to_global(st.p_ned_m)[2]
        return self.mav.highres_imu_encode(
            self._time_us(),
            float(f[0]),
            float(f[1]),
            float(f[2]),
            float(w[0]),
            float(w[1]),
            float(w[2]),
            float(mag[0]),
            float(mag[1]),
            float(mag[2]),
            isa_pressure_hpa(alt),
            0.0,
            alt,
            isa_temperature_c(alt),
            HIGHRES_FIELDS,
        )

    def _altitude(self) -> Any:
        st = self._st
        alt = self.geo.to_global(st.p_ned_m)[2]
        home_alt = self.geo.to_global(self.commander.home_p_ned_m)[2]
        return self.mav.altitude_encode(
            self._time_us(),
            alt,  # monotonic: PX4's barometric altitude; the shim's is the true one
            alt,
            -float(st.p_ned_m[2]),
            alt - home_alt,
            math.nan,  # no terrain estimate
            math.nan,  # no distance sensor
        )

    def _odometry(self) -> Any:
        st = self._st
        p, w = st.p_ned_m, st.w_frd_rad_s
        v_frd = st.R_ned_frd.T @ st.v_ned_m_s  # PX4 sends velocity in the child (body) frame
        unknown = [math.nan] + [0.0] * 20  # MAVLink: NaN first = covariance unknown
        return self.mav.odometry_encode(
            self._time_us(),
            _common.MAV_FRAME_LOCAL_NED,
            _common.MAV_FRAME_BODY_FRD,
            float(p[0]),
            float(p[1]),
            float(p[2]),
            [float(x) for x in st.q_ned_frd],
            float(v_frd[0]),
            float(v_frd[1]),
            float(v_frd[2]),
            float(w[0]),
            float(w[1]),
            float(w[2]),
            unknown,
            unknown,
            0,
            _common.MAV_ESTIMATOR_TYPE_AUTOPILOT,
            100,
        )

    def _gps_global_origin(self) -> Any:
        g = self.geo
        return self.mav.gps_global_origin_encode(
            int(round(g.lat_deg * 1e7)),
            int(round(g.lon_deg * 1e7)),
            int(round(g.alt_m * 1000)),
            self._time_us(),
        )

    def _ping_request(self) -> Any:
        """PX4 pings every link (target 0/0: a request) to measure its latency."""
        self._ping_seq = (getattr(self, "_ping_seq", -1) + 1) & 0xFFFFFFFF
        return self.mav.ping_encode(self._time_us(), self._ping_seq, 0, 0)

    def _position_target_local_ned(self) -> Any | None:
        """What the position controller is asked for; none while it does not run
        (disarmed, landed idle, rate or attitude setpoints), as PX4 publishes none then."""
        tgt = self.commander.last_target
        if tgt.mode != "setpoint":
            return None
        p, v, a = tgt.p_ned_m, tgt.v_ned_m_s, tgt.a_ned_m_s2
        mask = 0
        for bits, vec in ((_IGNORE_POS, p), (_IGNORE_VEL, v), (_IGNORE_ACC, a)):
            if np.isnan(vec).all():
                mask |= bits
        mask |= 0 if math.isfinite(tgt.yaw_rad) else _IGNORE_YAW
        mask |= 0 if math.isfinite(tgt.yaw_rate_rad_s) else _IGNORE_YAW_RATE
        return self.mav.position_target_local_ned_encode(
            self._boot_ms(),
            _common.MAV_FRAME_LOCAL_NED,
            mask,
            *(float(x) for x in p),
            *(float(x) for x in v),
            *(float(x) for x in a),
            float(tgt.yaw_rad),
            float(tgt.yaw_rate_rad_s),
        )

    def _scaled_pressure(self) -> Any:
        alt = self.geo.to_global(self._st.p_ned_m)[2]
        return self.mav.scaled_pressure_encode(
            self._boot_ms(), isa_pressure_hpa(alt), 0.0, int(round(isa_temperature_c(alt) * 100))
        )

    def _vibration(self) -> Any:
        # The simulated airframe does not vibrate and its accelerometer never clips.
        return self.mav.vibration_encode(self._time_us(), 0.0, 0.0, 0.0, 0, 0, 0)
