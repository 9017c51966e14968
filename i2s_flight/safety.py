"""The one safety governor: every setpoint goes through :func:`govern` before the vehicle
(a multirotor's body velocity and yaw rate) or :func:`govern_twist` before the arm (a 6-DoF
camera twist, at the end of this module).

:func:`govern` is a pure function of the requested command, the command sent last time,
the time since then, what telemetry says about the vehicle and the limits. It returns the
command actually to send and the reasons it differs from the request. It never raises on
its inputs (a bad input makes it hold instead); only :class:`SafetyLimits` raises, when it
is built with a bad value.

The steps, in order (later ones win):

1. ``nan``: a non-finite velocity or yaw rate -> hold (zero command), nothing else applies.
2. ``stale`` / ``telemetry_nan``: no vehicle snapshot (the caller passes ``None`` when
   telemetry is missing or too old) or a non-finite one -> hold: the fence can't be checked.
3. ``speed_xy``, ``speed_up``, ``speed_down``, ``yaw_rate``: clip the horizontal speed
   (direction kept), the climb and sink rates and the yaw rate.
4. ``slew``, ``yaw_slew``: the velocity vector may change by at most
   ``max_accel_m_s2 * dt_s`` (Euclidean norm, body frame) from the previous *sent* command,
   the yaw rate by ``max_yaw_accel_rad_s2 * dt_s``. No previous command: no slew limit.
   ``dt_s`` that is negative or not finite counts as 0 (no change allowed).
5. ``geofence_radius``, ``geofence_alt_max``, ``geofence_alt_min``: once the vehicle is
   within ``fence_margin_m`` of the horizontal circle (``geofence_radius_m`` around home)
   or of the altitude band (``min_alt_m`` .. ``max_alt_m`` above home; the floor only when
   ``in_air``), or beyond it, the velocity component that points further out is removed:
   the vehicle holds at the fence, motion back inside and along it is allowed. The vehicle's
   present outward speed moves the test earlier by its stopping distance
   ``v**2 / (2 * max_accel_m_s2)``. The body velocity is rotated into NED by yaw only, as
   PX4 reads MAV_FRAME_BODY_NED (z stays down).

The fence overrides the slew: outward motion at the fence stops in one step and the
autopilot's own acceleration limits shape the stop, so the margin must cover the
autopilot's stopping distance at the top speed (defaults: 1 m/s, ~0.35 m < 0.5 m).
Everything else holds always: the output is finite and within the speed, climb, sink and
yaw-rate limits whatever the input, and an output equal to the request has no reasons.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np

from i2s_flight.types import BodyVelocityCommand, Twist

REASONS: tuple[str, ...] = (
    "nan",
    "stale",
    "telemetry_nan",
    "speed_xy",
    "speed_up",
    "speed_down",
    "yaw_rate",
    "slew",
    "yaw_slew",
    "geofence_radius",
    "geofence_alt_max",
    "geofence_alt_min",
)
"""Every reason :func:`govern` can give, in the order its steps run."""

# Clip only what exceeds a limit by more than this: makes governing idempotent in floats.
_TOL = 1e-9


class SafetyLimitsError(ValueError):
    """A :class:`SafetyLimits` field has a bad value; ``field`` names it."""

    def __init__(self, field: str, value: object, expected: str) -> None:
        super().__init__(f"SafetyLimits.{field}: {expected}, got {value!r}")
        self.field = field
        self.value = value
        self.expected = expected


NON_NEGATIVE_FIELDS = frozenset({"min_alt_m", "fence_margin_m"})
"""The SafetyLimits fields that may be 0 (the rest must be > 0); the mission schema
derives its overrides from them."""


@dataclass(frozen=True)
class SafetyLimits:
    """What the governor allows. Altitudes are above home; speeds are magnitudes."""

    max_speed_xy_m_s: float = 1.0
    max_speed_up_m_s: float = 0.5
    max_speed_down_m_s: float = 0.5
    max_yaw_rate_rad_s: float = 0.8
    max_accel_m_s2: float = 1.5
    max_yaw_accel_rad_s2: float = 2.0
    geofence_radius_m: float = 15.0
    min_alt_m: float = 0.3
    max_alt_m: float = 5.0
    fence_margin_m: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(
                value, (int, float, np.integer, np.floating)
            ):
                raise SafetyLimitsError(f.name, value, "expected a number")
            value = float(value)
            if not math.isfinite(value):
                raise SafetyLimitsError(f.name, value, "must be finite")
            if f.name in NON_NEGATIVE_FIELDS:
                if value < 0.0:
                    raise SafetyLimitsError(f.name, value, "must be >= 0")
            elif value <= 0.0:
                raise SafetyLimitsError(f.name, value, "must be > 0")
            object.__setattr__(self, f.name, value)
        if self.min_alt_m >= self.max_alt_m:
            raise SafetyLimitsError(
                "min_alt_m", self.min_alt_m, f"must be < max_alt_m ({self.max_alt_m})"
            )
        if self.fence_margin_m >= self.geofence_radius_m:
            raise SafetyLimitsError(
                "fence_margin_m",
                self.fence_margin_m,
                f"must be < geofence_radius_m ({self.geofence_radius_m})",
            )


@dataclass(frozen=True)
class VehicleSnapshot:
    """What telemetry says, relative to home: NED position and velocity, yaw, in-air flag.

    Non-finite values are accepted here so that the governor can refuse them (it holds).
    """

    p_ned_m: np.ndarray
    yaw_rad: float
    v_ned_m_s: np.ndarray
    in_air: bool
    stamp_s: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "p_ned_m", np.asarray(self.p_ned_m, dtype=np.float64).reshape(3))
        object.__setattr__(
            self, "v_ned_m_s", np.asarray(self.v_ned_m_s, dtype=np.float64).reshape(3)
        )
        object.__setattr__(self, "yaw_rad", float(self.yaw_rad))
        object.__setattr__(self, "in_air", bool(self.in_air))

    @property
    def alt_m(self) -> float:
        """Height above home (NED z is down)."""
        return -float(self.p_ned_m[2])

    def is_finite(self) -> bool:
        return bool(
            np.all(np.isfinite(self.p_ned_m))
            and np.all(np.isfinite(self.v_ned_m_s))
            and math.isfinite(self.yaw_rad)
        )


@dataclass(frozen=True)
class GovernorResult:
    """The command actually sent, why it differs from the request, and whether it does."""

    command: BodyVelocityCommand
    reasons: tuple[str, ...] = ()
    clipped: bool = False


def _norm(v: np.ndarray) -> float:
    """Euclidean norm without overflow for huge finite components."""
    scale = float(np.max(np.abs(v))) if v.size else 0.0
    if scale == 0.0:
        return 0.0
    return scale * float(np.linalg.norm(v / scale))


def _clip_norm(v: np.ndarray, limit: float) -> np.ndarray | None:
    """``v`` scaled down to norm ``limit`` (direction kept), or None if already within."""
    n = _norm(v)
    if n <= limit + _TOL:
        return None
    scale = float(np.max(np.abs(v)))
    unit = v / scale
    return unit * (limit / float(np.linalg.norm(unit)))


def _clip_speeds(
    v: np.ndarray, yaw_rate: float, limits: SafetyLimits, reasons: list[str] | None
) -> tuple[np.ndarray, float]:
    v = v.copy()
    xy = _clip_norm(v[:2], limits.max_speed_xy_m_s)
    if xy is not None:
        v[:2] = xy
        if reasons is not None:
            reasons.append("speed_xy")
    if v[2] < -limits.max_speed_up_m_s - _TOL:
        v[2] = -limits.max_speed_up_m_s
        if reasons is not None:
            reasons.append("speed_up")
    elif v[2] > limits.max_speed_down_m_s + _TOL:
        v[2] = limits.max_speed_down_m_s
        if reasons is not None:
            reasons.append("speed_down")
    if abs(yaw_rate) > limits.max_yaw_rate_rad_s + _TOL:
        yaw_rate = math.copysign(limits.max_yaw_rate_rad_s, yaw_rate)
        if reasons is not None:
            reasons.append("yaw_rate")
    return v, yaw_rate


def _stopping_distance_m(speed_m_s: float, limits: SafetyLimits) -> float:
    s = max(speed_m_s, 0.0)
    return s * s / (2.0 * limits.max_accel_m_s2)


def _apply_geofence(
    v_body: np.ndarray, vehicle: VehicleSnapshot, limits: SafetyLimits, reasons: list[str]
) -> np.ndarray:
    v = v_body.copy()
    p, v_now = vehicle.p_ned_m, vehicle.v_ned_m_s
    m = limits.fence_margin_m

    # Horizontal circle around home.
    r = float(math.hypot(float(p[0]), float(p[1])))
    if r > 0.0:
        n_hat = np.array([p[0] / r, p[1] / r])
        v_out_now = float(v_now[:2] @ n_hat)
        if r + _stopping_distance_m(v_out_now, limits) >= limits.geofence_radius_m - m:
            c, s = math.cos(vehicle.yaw_rad), math.sin(vehicle.yaw_rad)
            v_ned_xy = np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])
            outward = float(v_ned_xy @ n_hat)
            if outward > _TOL:
                v_ned_xy = v_ned_xy - outward * n_hat
                v[0] = c * v_ned_xy[0] + s * v_ned_xy[1]
                v[1] = -s * v_ned_xy[0] + c * v_ned_xy[1]
                reasons.append("geofence_radius")

    # Altitude band (NED z down: climbing is v[2] < 0).
    alt = vehicle.alt_m
    climb_now = -float(v_now[2])
    if alt + _stopping_distance_m(climb_now, limits) >= limits.max_alt_m - m and v[2] < -_TOL:
        v[2] = 0.0
        reasons.append("geofence_alt_max")
    if (
        vehicle.in_air
        and alt - _stopping_distance_m(-climb_now, limits) <= limits.min_alt_m + m
        and v[2] > _TOL
    ):
        v[2] = 0.0
        reasons.append("geofence_alt_min")
    return v


def _hold(cmd: BodyVelocityCommand, reason: str, finite: bool) -> GovernorResult:
    if finite and not np.any(cmd.v_level_frd_m_s) and cmd.yaw_rate_rad_s == 0.0:
        return GovernorResult(cmd, (), False)  # already a hold: nothing was changed
    held = BodyVelocityCommand(np.zeros(3), 0.0, cmd.stamp_s, cmd.source)
    return GovernorResult(held, (reason,), True)


def govern(
    cmd: BodyVelocityCommand,
    previous: BodyVelocityCommand | None,
    dt_s: float,
    vehicle: VehicleSnapshot | None,
    limits: SafetyLimits,
) -> GovernorResult:
    """Return the command to send instead of ``cmd`` and the reasons it differs.

    ``previous`` is the command sent last time (``GovernorResult.command``), ``dt_s`` the
    time since it was sent, ``vehicle`` the latest telemetry or ``None`` when it is missing
    or too old. See the module docstring for the steps and their order.
    """
    v_req = cmd.v_level_frd_m_s
    yaw_req = float(cmd.yaw_rate_rad_s)

    # 1. Non-finite request -> hold.
    finite = bool(np.all(np.isfinite(v_req))) and math.isfinite(yaw_req)
    if not finite:
        return _hold(cmd, "nan", finite=False)

    # 2. No (usable) telemetry -> hold: the fence can't be checked.
    if vehicle is None:
        return _hold(cmd, "stale", finite=True)
    if not vehicle.is_finite():
        return _hold(cmd, "telemetry_nan", finite=True)

    reasons: list[str] = []

    # 3. Speed, climb, sink and yaw-rate limits.
    v, yaw_rate = _clip_speeds(v_req, yaw_req, limits, reasons)

    # 4. Slew relative to the previous sent command (itself brought within the limits).
    if previous is not None:
        v_prev = previous.v_level_frd_m_s
        yaw_prev = float(previous.yaw_rate_rad_s)
        if bool(np.all(np.isfinite(v_prev))) and math.isfinite(yaw_prev):
            v_prev, yaw_prev = _clip_speeds(v_prev, yaw_prev, limits, None)
            dt = float(dt_s) if math.isfinite(dt_s) and dt_s > 0.0 else 0.0
            dv_max = limits.max_accel_m_s2 * dt
            dv = v - v_prev
            n = _norm(dv)
            if n > dv_max + _TOL:
                v = v_prev + dv * (dv_max / n)
                reasons.append("slew")
            dyaw_max = limits.max_yaw_accel_rad_s2 * dt
            dyaw = yaw_rate - yaw_prev
            if abs(dyaw) > dyaw_max + _TOL:
                yaw_rate = yaw_prev + math.copysign(dyaw_max, dyaw)
                reasons.append("yaw_slew")

    # 5. Geofence: no motion further out once within the margin of the fence.
    v = _apply_geofence(v, vehicle, limits, reasons)

    if not reasons:
        return GovernorResult(cmd, (), False)
    sent = BodyVelocityCommand(v, yaw_rate, cmd.stamp_s, cmd.source)
    return GovernorResult(sent, tuple(reasons), True)


# ---------------------------------------------------------------------------- 6-DoF twists
#
# The manipulator's governor: the core commands an arm with a 6-DoF camera twist (what the
# visual-servoing controller outputs), so the limits are on the twist itself. Like
# :func:`govern`, :func:`govern_twist` is pure, never raises on its inputs and returns what
# is actually to be sent with the reasons. Steps, in order:
#
# 1. ``nan``: a non-finite component -> the zero twist, nothing else applies.
# 2. ``speed``, ``rate``: if the linear speed exceeds ``max_speed_m_s`` or the angular rate
#    ``max_rate_rad_s``, the whole twist is scaled down by one factor, so its 6-D direction
#    (the image motion the controller asked for) is kept.
# 3. ``slew``: the change from the previous *sent* twist (itself brought within the limits)
#    is scaled down by one factor so that the linear part changes by at most
#    ``max_accel_m_s2 * dt_s`` and the angular part by ``max_ang_accel_rad_s2 * dt_s``.
#    ``dt_s`` is on the robot's clock (sim time in lockstep); negative or non-finite counts
#    as 0. A stop (the zero twist) is never slew-limited: a hold must take effect at once,
#    and an arm decelerates within its own controller's limits.
#
# The output is finite and within the speed and rate limits whatever the input, and an
# output equal to the request has no reasons.

TWIST_REASONS: tuple[str, ...] = ("nan", "speed", "rate", "slew")
"""Every reason :func:`govern_twist` can give, in the order its steps run."""


@dataclass(frozen=True)
class TwistLimits:
    """What the twist governor allows a manipulator's camera (speeds are norms)."""

    max_speed_m_s: float = 0.15
    max_rate_rad_s: float = 0.6
    max_accel_m_s2: float = 0.5
    max_ang_accel_rad_s2: float = 2.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or not isinstance(
                value, (int, float, np.integer, np.floating)
            ):
                raise TwistLimitsError(f.name, value, "expected a number")
            value = float(value)
            if not (math.isfinite(value) and value > 0.0):
                raise TwistLimitsError(f.name, value, "must be finite and > 0")
            object.__setattr__(self, f.name, value)


class TwistLimitsError(SafetyLimitsError):
    """A :class:`TwistLimits` field has a bad value; ``field`` names it."""

    def __init__(self, field: str, value: object, expected: str) -> None:
        ValueError.__init__(self, f"TwistLimits.{field}: {expected}, got {value!r}")
        self.field = field
        self.value = value
        self.expected = expected


def _twist_parts(twist: Twist) -> tuple[np.ndarray, np.ndarray]:
    return np.asarray(twist.v_m_s, dtype=np.float64), np.asarray(twist.w_rad_s, dtype=np.float64)


def _speed_scale(v: np.ndarray, w: np.ndarray, limits: TwistLimits) -> tuple[float, list[str]]:
    """One factor that brings both norms within their limits, and which limits bit."""
    scale, reasons = 1.0, []
    nv, nw = _norm(v), _norm(w)
    if nv > limits.max_speed_m_s + _TOL:
        scale = min(scale, limits.max_speed_m_s / nv)
        reasons.append("speed")
    if nw > limits.max_rate_rad_s + _TOL:
        scale = min(scale, limits.max_rate_rad_s / nw)
        reasons.append("rate")
    return scale, reasons


def govern_twist(
    twist: Twist, previous: Twist | None, dt_s: float, limits: TwistLimits
) -> tuple[Twist, tuple[str, ...]]:
    """Return the twist to send instead of ``twist`` and the reasons it differs.

    ``previous`` is the twist sent last time (in the same frame; another frame, or None,
    means no slew limit), ``dt_s`` the robot time since it was sent. See the comment above
    :data:`TWIST_REASONS` for the steps.
    """
    v, w = _twist_parts(twist)

    # 1. Non-finite -> stop.
    if not (np.all(np.isfinite(v)) and np.all(np.isfinite(w))):
        return Twist.zero(twist.frame), ("nan",)
    if not (np.any(v) or np.any(w)):
        return twist, ()  # a stop passes as it is (never slew-limited)

    # 2. Speed and rate: one factor for the whole twist.
    scale, reasons = _speed_scale(v, w, limits)
    if scale < 1.0:
        v, w = v * scale, w * scale

    # 3. Slew from the previous sent twist (brought within the limits first).
    if previous is not None and previous.frame == twist.frame:
        pv, pw = _twist_parts(previous)
        if np.all(np.isfinite(pv)) and np.all(np.isfinite(pw)):
            p_scale, _ = _speed_scale(pv, pw, limits)
            pv, pw = pv * p_scale, pw * p_scale
            dt = float(dt_s) if math.isfinite(dt_s) and dt_s > 0.0 else 0.0
            dv, dw = v - pv, w - pw
            k = 1.0
            ndv, ndw = _norm(dv), _norm(dw)
            if ndv > limits.max_accel_m_s2 * dt + _TOL:
                k = min(k, limits.max_accel_m_s2 * dt / ndv)
            if ndw > limits.max_ang_accel_rad_s2 * dt + _TOL:
                k = min(k, limits.max_ang_accel_rad_s2 * dt / ndw)
            if k < 1.0:
                v, w = pv + k * dv, pw + k * dw
                reasons.append("slew")

    if not reasons:
        return twist, ()
    return Twist(v, w, twist.frame), tuple(reasons)
