"""``oracle``: PRIVILEGED simulator foresight. Simulation only; it needs no model.

It knows where the door is (:class:`DoorGeometry`, plain numbers handed in by the app
from the mission or the simulator) and where the camera truly is (the observation's
``frame.pose_true``, which only a simulator fills). From those it builds an expert path
and asks the simulator, through the shim's render queryable (``keys.render(vehicle,
camera)`` over Zenoh), for the view at the next waypoint. It stands in for the learned
foresight model when testing the loop, and gives the upper bound of what perfect
foresight achieves.

The expert path (:func:`expert_path`), built at the first ``imagine()`` of an episode:

1. Start: the camera pose of that first observation, without its roll (a hovering
   multirotor's camera is level up to its mount pitch, which is kept).
2. End: ``standoff_m`` (1 m) in front of the door centre, along its normal, at the start
   camera height clipped into the opening (or ``end_down_m``), facing along the normal.
3. Between: a quadratic Bezier that leaves towards the end and arrives along the door
   normal, the heading turning linearly with distance; waypoints every <= ``spacing_m``
   (0.4 m) of arc length, the last one the end pose.

Each ``imagine()`` returns the view at the next waypoint ahead of the current true pose:
the first whose arc length exceeds the camera's progress along the path by ``lead_m``
(half a spacing), and never one before the waypoint after the last one returned, so the
oracle never hands out the same view twice before the end. At the last waypoint it keeps
returning that same view (the same array), so successive subgoals stop changing and
Algorithm 1's ``eps_p`` test ends the loop in front of the door.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from i2s_flight.foresight.base import (
    LEVEL_VIEW,
    ForesightError,
    ForesightTimeout,
    Observation,
    Subgoal,
    check_subgoal,
)
from i2s_flight.frames import make_transform, matrix_to_quat, quat_to_matrix, wrap_angle
from i2s_flight.link import keys
from i2s_flight.link.codec import PayloadError, decode_frame, encode_pose
from i2s_flight.link.config import DEFAULT_SIM_ENDPOINT, ZenohSettings, open_session
from i2s_flight.types import Frame, Pose

log = logging.getLogger(__name__)


def _vec3(name: str, value: Any) -> np.ndarray:
    v = np.asarray(value, dtype=np.float64).reshape(-1)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{name}: expected 3 finite numbers, got {value!r}")
    return v


@dataclass(frozen=True)
class DoorGeometry:
    """A door opening in NED: ``center_ned_m`` is the centre of the clear opening (on the
    wall's mid-plane), ``normal_ned`` the horizontal direction it is crossed in.
    ``DoorGeometry.from_json(world.door.to_json())`` takes the simulator's door."""

    center_ned_m: np.ndarray
    width_m: float
    height_m: float
    normal_ned: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0]))

    def __post_init__(self) -> None:
        c = _vec3("DoorGeometry.center_ned_m", self.center_ned_m)
        n = _vec3("DoorGeometry.normal_ned", self.normal_ned)
        n[2] = 0.0
        if np.linalg.norm(n) < 1e-6:
            raise ValueError(
                f"DoorGeometry.normal_ned: must have a horizontal part, got {self.normal_ned!r}"
            )
        for name in ("width_m", "height_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ValueError(f"DoorGeometry.{name}: must be finite and > 0, got {value!r}")
        object.__setattr__(self, "center_ned_m", c)
        object.__setattr__(self, "normal_ned", n / np.linalg.norm(n))

    @classmethod
    def from_json(cls, data: Mapping[str, Any]) -> DoorGeometry:
        try:
            return cls(
                center_ned_m=np.asarray(data["center_ned_m"], dtype=np.float64),
                width_m=float(data["width_m"]),
                height_m=float(data["height_m"]),
                normal_ned=np.asarray(data.get("normal_ned", (1.0, 0.0, 0.0)), dtype=np.float64),
            )
        except KeyError as e:
            raise ValueError(
                f"DoorGeometry.from_json: missing {e.args[0]!r}; expected center_ned_m, "
                "width_m, height_m[, normal_ned]"
            ) from None

    @property
    def lateral_ned(self) -> np.ndarray:
        """Unit vector along the opening's width, to the right of the crossing direction."""
        lat = np.cross(np.array([0.0, 0.0, 1.0]), self.normal_ned)
        return lat / np.linalg.norm(lat)

    def to_json(self) -> dict[str, Any]:
        return {
            "center_ned_m": self.center_ned_m.tolist(),
            "width_m": self.width_m,
            "height_m": self.height_m,
            "normal_ned": self.normal_ned.tolist(),
        }


def camera_rotation(heading_rad: float, elevation_rad: float) -> np.ndarray:
    """``R_ned_cam`` of a camera with no roll whose optical axis points at ``heading_rad``
    (from north, towards east) and ``elevation_rad`` above the horizon."""
    ch, sh = math.cos(heading_rad), math.sin(heading_rad)
    ce, se = math.cos(elevation_rad), math.sin(elevation_rad)
    z = np.array([ce * ch, ce * sh, -se])  # optical axis
    x = np.array([-sh, ch, 0.0])  # image right, horizontal
    y = np.cross(z, x)  # image down
    return np.stack([x, y, z], axis=1)


def camera_heading_elevation(R_ned_cam: np.ndarray) -> tuple[float, float]:
    z = np.asarray(R_ned_cam, dtype=np.float64)[:, 2]
    return math.atan2(z[1], z[0]), math.asin(float(np.clip(-z[2], -1.0, 1.0)))


@dataclass(frozen=True)
class ExpertPath:
    """Waypoints ``T_ned_cam`` (4x4) at arc lengths ``s_m`` (metres from the start) along a
    densely sampled curve ``curve_ned_m`` with arc lengths ``curve_s_m``."""

    waypoints: tuple[np.ndarray, ...]
    s_m: np.ndarray
    curve_ned_m: np.ndarray
    curve_s_m: np.ndarray
    spacing_m: float

    @property
    def length_m(self) -> float:
        return float(self.curve_s_m[-1])

    def __len__(self) -> int:
        return len(self.waypoints)

    def progress_m(self, p_ned_m: np.ndarray) -> float:
        """Arc length of the curve point nearest to ``p_ned_m``."""
        d = np.linalg.norm(self.curve_ned_m - np.asarray(p_ned_m, dtype=np.float64), axis=1)
        return float(self.curve_s_m[int(np.argmin(d))])


def expert_path(
    T_start_ned_cam: np.ndarray,
    door: DoorGeometry,
    *,
    spacing_m: float = 0.4,
    standoff_m: float = 1.0,
    end_down_m: float | None = None,
    margin_m: float = 0.3,
) -> ExpertPath:
    """The path from a start camera pose to ``standoff_m`` in front of the door (see the
    module docstring). ``end_down_m``: the end's NED z (default: the start's, clipped to
    ``margin_m`` inside the opening)."""
    if not (math.isfinite(spacing_m) and spacing_m > 0):
        raise ValueError(f"expert_path: spacing_m must be > 0, got {spacing_m}")
    if not (math.isfinite(standoff_m) and standoff_m >= 0):
        raise ValueError(f"expert_path: standoff_m must be >= 0, got {standoff_m}")
    T0 = np.asarray(T_start_ned_cam, dtype=np.float64)
    if T0.shape != (4, 4) or not np.all(np.isfinite(T0)):
        raise ValueError(f"expert_path: T_start_ned_cam must be a finite 4x4, got {T0.shape}")
    # 1. Start.
    p0 = T0[:3, 3]
    heading0, elevation = camera_heading_elevation(T0[:3, :3])
    # 2. End.
    n = door.normal_ned
    top = door.center_ned_m[2] - door.height_m / 2.0  # NED z of the lintel (up is -z)
    bottom = door.center_ned_m[2] + door.height_m / 2.0
    m = min(margin_m, door.height_m / 4.0)
    if end_down_m is None:
        z_end = float(np.clip(p0[2], top + m, bottom - m))
    elif top < end_down_m < bottom:
        z_end = float(end_down_m)
    else:
        raise ValueError(
            f"expert_path: end_down_m={end_down_m} is outside the opening (z from {top:.2f} "
            f"to {bottom:.2f} m NED)"
        )
    p_end = door.center_ned_m - standoff_m * n
    p_end[2] = z_end
    heading_end = math.atan2(n[1], n[0])
    # 3. Between: quadratic Bezier p0 -> control -> p_end, arriving along the normal.
    approach = max(0.0, float(np.dot(p_end - p0, n)))
    ctrl = p_end - 0.5 * approach * n
    ctrl[2] = 0.5 * (p0[2] + z_end)
    u = np.linspace(0.0, 1.0, 801)[:, None]
    curve = (1 - u) ** 2 * p0 + 2 * (1 - u) * u * ctrl + u**2 * p_end
    seg = np.linalg.norm(np.diff(curve, axis=0), axis=1)
    curve_s = np.concatenate([[0.0], np.cumsum(seg)])
    length = float(curve_s[-1])
    count = max(1, math.ceil(length / spacing_m - 1e-9))
    s_wp = np.linspace(length / count, length, count)
    turn = wrap_angle(heading_end - heading0)
    waypoints = []
    for s in s_wp:
        p = np.array([np.interp(s, curve_s, curve[:, k]) for k in range(3)])
        frac = s / length if length > 1e-9 else 1.0
        R = camera_rotation(heading0 + frac * turn, elevation)
        waypoints.append(make_transform(R, p))
    waypoints[-1] = make_transform(camera_rotation(heading_end, elevation), p_end)
    return ExpertPath(
        waypoints=tuple(waypoints),
        s_m=s_wp,
        curve_ned_m=curve,
        curve_s_m=curve_s,
        spacing_m=length / count if length > 1e-9 else spacing_m,
    )


def _T_from_pose(pose: Pose) -> np.ndarray:
    return make_transform(quat_to_matrix(pose.q_wxyz), pose.p_m)


class OracleForesight:
    """PRIVILEGED foresight: renders the simulator's view along an expert path through the
    door (module docstring). Needs ``frame.pose_true`` and the shim's render queryable.

    ``session``: a Zenoh session to share (left open by :meth:`close`); else one is opened
    from ``settings`` (default: connect to ``endpoint``) at the first render.
    """

    name = "oracle"
    privileged = True

    def __init__(
        self,
        door: DoorGeometry | Mapping[str, Any],
        *,
        vehicle: str = "uav0",
        camera: str = "front",
        session: Any = None,
        endpoint: str = DEFAULT_SIM_ENDPOINT,
        settings: ZenohSettings | None = None,
        spacing_m: float = 0.4,
        standoff_m: float = 1.0,
        end_down_m: float | None = None,
        lead_m: float | None = None,
        timeout_s: float = 2.0,
    ) -> None:
        self.door = door if isinstance(door, DoorGeometry) else DoorGeometry.from_json(door)
        self.key = keys.render(vehicle, camera)
        self._session = session
        self._own_session = session is None
        self._settings = settings or ZenohSettings.client(endpoint)
        self._session_lock = threading.Lock()
        if not timeout_s > 0:
            raise ValueError(f"OracleForesight.timeout_s: must be > 0, got {timeout_s}")
        self.timeout_s = timeout_s
        self.spacing_m, self.standoff_m, self.end_down_m = spacing_m, standoff_m, end_down_m
        self._lead_m = lead_m
        self.path: ExpertPath | None = None
        self._last_index = -1
        self._views: dict[int, Frame] = {}
        self.renders = 0

    # --- episode --------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the path: the next ``imagine()`` builds one from its observation."""
        self.path = None
        self._last_index = -1
        self._views = {}

    def plan(self, T_start_ned_cam: np.ndarray) -> ExpertPath:
        """Build (and keep) the expert path from this start pose; ``imagine()`` does this
        on its first call."""
        self.reset()
        self.path = expert_path(
            T_start_ned_cam,
            self.door,
            spacing_m=self.spacing_m,
            standoff_m=self.standoff_m,
            end_down_m=self.end_down_m,
        )
        return self.path

    def next_index(self, p_ned_m: np.ndarray) -> int:
        """The waypoint the next subgoal is rendered at (module docstring)."""
        path = self.path
        if path is None:
            raise ForesightError("oracle: no path yet; call plan() or imagine() first")
        lead = 0.5 * path.spacing_m if self._lead_m is None else self._lead_m
        progress = path.progress_m(p_ned_m)
        ahead = np.nonzero(path.s_m > progress + lead)[0]
        k = int(ahead[0]) if len(ahead) else len(path) - 1
        return min(max(k, self._last_index + 1), len(path) - 1)

    # --- rendering ------------------------------------------------------------------------
    def _ensure_session(self) -> Any:
        with self._session_lock:
            if self._session is None:
                try:
                    self._session = open_session(self._settings)
                except Exception as e:
                    raise ForesightError(
                        f"oracle: cannot open a Zenoh session with {self._settings}: {e}"
                    ) from e
            return self._session

    def _render_blocking(self, T_ned_cam: np.ndarray) -> Frame:
        session = self._ensure_session()
        pose = Pose(T_ned_cam[:3, 3], matrix_to_quat(T_ned_cam[:3, :3]), "ned", "camera")
        request = encode_pose(pose)
        deadline = time.monotonic() + self.timeout_s
        while True:
            left = deadline - time.monotonic()
            for reply in session.get(self.key, payload=request, timeout=max(left, 0.01)):
                ok = reply.ok
                if ok is None:
                    reason = reply.err.payload.to_string()
                    raise ForesightError(f"oracle: render on {self.key} refused: {reason}")
                try:
                    return decode_frame(ok.payload.to_bytes())
                except PayloadError as e:
                    raise ForesightError(f"oracle: render reply on {self.key}: {e}") from e
            # No reply. Right after a session opens, Zenoh may answer "nobody" at once
            # while the routes are still being learnt: ask again until the deadline.
            if time.monotonic() + 0.05 >= deadline:
                break
            time.sleep(0.05)
        raise ForesightTimeout(
            f"oracle: render on {self.key}: no reply within {self.timeout_s} s "
            "(is the simulator running, with its camera and Zenoh on?)"
        )

    async def view_at(self, T_ned_cam: np.ndarray) -> Frame:
        """The simulator's view at a camera pose (4x4 ``T_ned_cam``), rendered in a worker
        thread so the event loop keeps running."""
        T = np.asarray(T_ned_cam, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ForesightError(f"oracle: view_at needs a finite 4x4 T_ned_cam, got {T.shape}")
        frame = await asyncio.to_thread(self._render_blocking, T)
        self.renders += 1
        return frame

    # --- the protocol ---------------------------------------------------------------------
    async def imagine(self, observation: Observation, prompt: str) -> Subgoal:
        """The view at the next waypoint ahead of ``observation.frame.pose_true``.
        ``prompt`` is ignored: the oracle only knows how to cross the door."""
        t0 = time.perf_counter()
        pose = observation.frame.pose_true
        if pose is None:
            raise ForesightError(
                "oracle: the observation has no pose_true; the oracle is privileged and "
                "works only on simulator frames"
            )
        if (pose.parent, pose.child) != ("ned", "camera"):
            raise ForesightError(
                f"oracle: pose_true must be ned -> camera, got {pose.parent} -> {pose.child}"
            )
        if self.path is None:
            self.plan(_T_from_pose(pose))
        path = self.path
        assert path is not None
        k = self.next_index(pose.p_m)
        view = self._views.get(k)
        if view is None:
            view = await self.view_at(path.waypoints[k])
            view.rgb.flags.writeable = False
            self._views[k] = view
        self._last_index = k
        final = k == len(path) - 1
        T_cur = _T_from_pose(pose)
        T_rel = np.linalg.solve(T_cur, path.waypoints[k])  # the waypoint in this camera
        dyaw = wrap_angle(
            camera_heading_elevation(path.waypoints[k][:3, :3])[0]
            - camera_heading_elevation(T_cur[:3, :3])[0]
        )
        subgoal = Subgoal(
            rgb=view.rgb,
            stamp_s=observation.frame.stamp_s,
            source=self.name,
            info={
                "privileged": True,
                LEVEL_VIEW: True,  # rendered at a level camera pose along the path
                "waypoint": k,
                "waypoints": len(path),
                "final": final,
                # The move to the waypoint, as the warp editor predicts it (base.MOTION_KEYS).
                "t_m": [round(float(v), 4) for v in T_rel[:3, 3]],
                "dyaw_deg": round(math.degrees(dyaw), 2),
                "progress_m": path.progress_m(pose.p_m),
                "path_length_m": path.length_m,
                "latency_s": time.perf_counter() - t0,
            },
            pose_true=view.pose_true,
        )
        return check_subgoal(self.name, subgoal, observation)

    async def close(self) -> None:
        if self._own_session and self._session is not None:
            session, self._session = self._session, None
            await asyncio.to_thread(session.close)
