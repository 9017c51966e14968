"""The endpoint's telemetry: one builder per message it streams or answers with
(HEARTBEAT, SYS_STATUS, positions, attitude, battery, home, AUTOPILOT_VERSION, ...),
each encoding the current tick's vehicle and commander state as PX4 (or ArduCopter)
reports it. Builders only build; :class:`~sitl.mavlink_px4.MavlinkEndpoint` decides
when and where they go.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np
from pymavlink.dialects.v20 import common as _common

from sitl.dialects import CUSTOM_MODE_ENABLED, SAFETY_ARMED, Px4Modes
from sitl.geofence import FenceState, fence_state
from sitl.mavlink_core import EndpointCore

GRAVITY_M_S2 = 9.80665

# SYS_STATUS sensor bits (MAV_SYS_STATUS_SENSOR): what a healthy PX4 quad reports.
SENSORS_PRESENT = (
    _common.MAV_SYS_STATUS_SENSOR_3D_GYRO
    | _common.MAV_SYS_STATUS_SENSOR_3D_ACCEL
    | _common.MAV_SYS_STATUS_SENSOR_3D_MAG
    | _common.MAV_SYS_STATUS_SENSOR_ABSOLUTE_PRESSURE
    | _common.MAV_SYS_STATUS_SENSOR_GPS
    | _common.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
    | _common.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
    | _common.MAV_SYS_STATUS_SENSOR_YAW_POSITION
    | _common.MAV_SYS_STATUS_SENSOR_Z_ALTITUDE_CONTROL
    | _common.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL
    | _common.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    | _common.MAV_SYS_STATUS_AHRS
    | _common.MAV_SYS_STATUS_SENSOR_BATTERY
)
SENSOR_PREARM_CHECK = _common.MAV_SYS_STATUS_PREARM_CHECK


class TelemetryMixin(EndpointCore):
    """Message builders of :class:`~sitl.mavlink_px4.MavlinkEndpoint`."""

    def _telemetry_builders(self) -> dict[int, Callable[[], Any]]:
        """Message id -> builder: what streams, REQUEST_MESSAGE and the intervals know."""
        return {
            self._m.MAVLINK_MSG_ID_SYS_STATUS: self._sys_status,
            self._m.MAVLINK_MSG_ID_SYSTEM_TIME: self._system_time,
            self._m.MAVLINK_MSG_ID_GPS_RAW_INT: self._gps_raw_int,
            self._m.MAVLINK_MSG_ID_ATTITUDE: self._attitude,
            self._m.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: self._attitude_quaternion,
            self._m.MAVLINK_MSG_ID_LOCAL_POSITION_NED: self._local_position_ned,
            self._m.MAVLINK_MSG_ID_GLOBAL_POSITION_INT: self._global_position_int,
            self._m.MAVLINK_MSG_ID_VFR_HUD: self._vfr_hud,
            self._m.MAVLINK_MSG_ID_BATTERY_STATUS: self._battery_status,
            self._m.MAVLINK_MSG_ID_HOME_POSITION: self._home_position,
            self._m.MAVLINK_MSG_ID_EXTENDED_SYS_STATE: self._extended_sys_state,
            self._m.MAVLINK_MSG_ID_HEARTBEAT: self._heartbeat,
            self._m.MAVLINK_MSG_ID_AUTOPILOT_VERSION: self._autopilot_version,
        }

    def _heartbeat(self) -> Any:
        c = self.commander
        modes = self.dialect.modes
        flags = (
            modes.base_flags(c.mode, body_rates=c.offboard_kind == "rates")
            if isinstance(modes, Px4Modes)
            else modes.base_flags(c.mode)
        )
        base = CUSTOM_MODE_ENABLED | flags | (SAFETY_ARMED if c.armed else 0)
        m = self._m
        if c.crashed:
            status = m.MAV_STATE_EMERGENCY  # the shim's own: a real autopilot has no crash
        elif c.failsafe and (c.armed or self.dialect.name != "px4"):
            status = m.MAV_STATE_CRITICAL
        elif self.dialect.name == "ardupilot":
            # ArduCopter: BOOT while it initialises, then ``ap.land_complete ? STANDBY :
            # ACTIVE`` (Copter::send_heartbeat): STANDBY armed on the ground too.
            if self._t_s < c.realism.boot_s:
                status = m.MAV_STATE_BOOT
            else:
                status = m.MAV_STATE_STANDBY if c.landed else m.MAV_STATE_ACTIVE
        elif c.armed:
            status = m.MAV_STATE_ACTIVE
        elif not c.preflight_ok(self._t_s):
            # PX4 (HEARTBEAT.hpp): UNINIT while disarmed and unable to arm, so 0 after a
            # cold boot until its pre-arm checks pass, STANDBY once it could arm.
            status = m.MAV_STATE_UNINIT
        else:
            status = m.MAV_STATE_STANDBY
        return self.mav.heartbeat_encode(
            m.MAV_TYPE_QUADROTOR,
            self.dialect.mav_autopilot,
            base,
            self.dialect.modes.encode(c.mode),
            status,
            3,
        )

    def _battery_remaining(self) -> int:
        return int(max(0.0, 100.0 - 100.0 * self._armed_time_s / 1200.0))

    def _sys_status(self) -> Any:
        ready = not self.commander.crashed and self.commander.prearm_passed(self._t_s)
        health = SENSORS_PRESENT | (SENSOR_PREARM_CHECK if ready else 0)
        # PX4 reports its pre-arm check only in ``health``; ArduPilot in all three masks.
        present = SENSORS_PRESENT | (SENSOR_PREARM_CHECK if self.dialect.name == "ardupilot" else 0)
        enabled = present
        # The geofence (sitl/geofence.py): healthy unless the vehicle is outside an active
        # fence, which is what ground stations read a breach from.
        fence = self._fence()
        bit = _common.MAV_SYS_STATUS_GEOFENCE
        present |= bit if fence.present else 0
        enabled |= bit if fence.enabled else 0
        health |= bit if fence.healthy else 0
        return self.mav.sys_status_encode(
            present, enabled, health, 200, 16200, -1, self._battery_remaining(), 0, 0, 0, 0, 0, 0
        )

    def _fence(self) -> FenceState:
        rel = self._st.p_ned_m - self.commander.home_p_ned_m
        return fence_state(self.params, float(rel[0]), float(rel[1]), -float(rel[2]))

    def _system_time(self) -> Any:
        return self.mav.system_time_encode(int((self._unix0_s + self._t_s) * 1e6), self._boot_ms())

    def _gps_raw_int(self) -> Any:
        st = self._st
        lat, lon, alt = self.geo.to_global(st.p_ned_m)
        v = st.v_ned_m_s
        speed = math.hypot(v[0], v[1])
        cog = (math.degrees(math.atan2(v[1], v[0])) % 360.0) if speed > 0.1 else 0.0
        return self.mav.gps_raw_int_encode(
            int(self._t_s * 1e6),
            _common.GPS_FIX_TYPE_3D_FIX,
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(alt * 1000)),
            80,
            120,
            min(int(speed * 100), 65534),
            int(cog * 100) % 36000,
            12,
        )

    def _attitude(self) -> Any:
        st = self._st
        roll, pitch, yaw = st.euler_rad
        w = st.w_frd_rad_s
        return self.mav.attitude_encode(
            self._boot_ms(), roll, pitch, yaw, float(w[0]), float(w[1]), float(w[2])
        )

    def _attitude_quaternion(self) -> Any:
        st = self._st
        q = [float(x) for x in st.q_ned_frd]
        w = st.w_frd_rad_s
        return self.mav.attitude_quaternion_encode(
            self._boot_ms(),
            q[0],
            q[1],
            q[2],
            q[3],
            float(w[0]),
            float(w[1]),
            float(w[2]),
            [0.0, 0.0, 0.0, 0.0],
        )

    def _local_position_ned(self) -> Any:
        st = self._st
        p, v = st.p_ned_m, st.v_ned_m_s
        return self.mav.local_position_ned_encode(
            self._boot_ms(),
            float(p[0]),
            float(p[1]),
            float(p[2]),
            float(v[0]),
            float(v[1]),
            float(v[2]),
        )

    def _global_position_int(self) -> Any:
        st = self._st
        lat, lon, alt = self.geo.to_global(st.p_ned_m)
        rel = float(self.commander.home_p_ned_m[2] - st.p_ned_m[2])
        v = st.v_ned_m_s
        hdg = int(round(math.degrees(st.yaw_rad) % 360.0 * 100.0)) % 36000
        return self.mav.global_position_int_encode(
            self._boot_ms(),
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(alt * 1000)),
            int(round(rel * 1000)),
            _i16(v[0] * 100),
            _i16(v[1] * 100),
            _i16(v[2] * 100),
            hdg,
        )

    def _vfr_hud(self) -> Any:
        st = self._st
        v = st.v_ned_m_s
        speed = math.hypot(v[0], v[1])
        _, _, alt = self.geo.to_global(st.p_ned_m)
        # Throttle from the specific force, scaled so that hover reads ~40 % (approximate).
        f = float(np.linalg.norm(st.a_ned_m_s2 - np.array([0.0, 0.0, GRAVITY_M_S2])))
        throttle = int(min(100.0, 40.0 * f / GRAVITY_M_S2)) if self.commander.armed else 0
        heading = int(math.degrees(st.yaw_rad) % 360.0)
        return self.mav.vfr_hud_encode(speed, speed, heading, throttle, alt, -float(v[2]))

    def _battery_status(self) -> Any:
        cells = [4050, 4050, 4050, 4050] + [65535] * 6
        return self.mav.battery_status_encode(
            0, 1, 1, 32767, cells, -1, -1, -1, self._battery_remaining(), 0, 1
        )

    def _home_position(self) -> Any:
        # PX4 moves the home it reports after take-off (sitl/realism.py, COM_HOME_EN); the
        # commander keeps its own for RTL and take-off.
        cmd = self.commander
        home = cmd.home_p_ned_m.copy()
        home[2] += self.home_drift.update(self._t_s, cmd.t_armed_s, cmd.armed and not cmd.landed)
        lat, lon, alt = self.geo.to_global(home)
        h = 0.5 * self.commander.home_yaw_rad
        return self.mav.home_position_encode(
            int(round(lat * 1e7)),
            int(round(lon * 1e7)),
            int(round(alt * 1000)),
            float(home[0]),
            float(home[1]),
            float(home[2]),
            [math.cos(h), 0.0, 0.0, math.sin(h)],
            0.0,
            0.0,
            0.0,
            int(self._t_s * 1e6),
        )

    def _extended_sys_state(self) -> Any:
        return self.mav.extended_sys_state_encode(0, int(self.commander.landed_state))

    def _autopilot_version(self) -> Any:
        uid = (0x4932_5346 << 32) | (self.ports.api_local << 8) | self.sysid
        return self.mav.autopilot_version_encode(
            self.dialect.capabilities,
            self.dialect.flight_sw_version,
            0,
            0,
            0,
            [0] * 8,
            [0] * 8,
            [0] * 8,
            0,
            0,
            uid,
        )


def _i16(x: float) -> int:
    return int(max(-32767, min(32767, round(float(x)))))
