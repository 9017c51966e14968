"""A flight as a Rerun recording (``<run>/flight.rrd``): one converter from the flight log's
records, the run folder's images and the camera's frames to Rerun calls.

The JSONL log (:mod:`.flightlog`) stays the source of truth; the recording is a view of it
that the Rerun viewer scrubs on one timeline, ``sim_time`` (the log's clock: sim time in
SITL). The same :class:`FlightRecording` is fed live during a flight
(:mod:`.recorder`, off the event loop) and from a finished run folder
(:func:`record_run`, ``i2s-flight view RUN_DIR``), so both give the same streams.

Entities (NED world frame, metres, seconds):

- ``camera/image``: every :data:`CAMERA_EVERY`-th camera frame, downsampled (live only: a run
  folder keeps no camera frames);
- ``foresight/subgoal``, ``foresight/reached``: each imagined subgoal and the view the
  servo reached for it (``images/subgoals/``, ``images/reached/``);
- ``world/vehicle`` (the estimated pose: ``telemetry`` records), ``world/trajectory/
  estimated``; ``world/trajectory/true`` and ``world/door`` from the SITL judge's record
  (``judge.json``), ``world/camera_true`` from a privileged frame's true pose; an arm
  mission's ``world/scene`` (its objects as boxes) and ``world/goal_camera``;
- ``signals/setpoint/{requested,sent}`` (one series per axis: forward, right, down m/s
  and yaw rate rad/s; an arm's camera twist), ``signals/photometric_error``,
  ``signals/speeds`` (``speed_m_s``, ``rot_speed_rad_s``), ``signals/subgoal``;
- ``log/governor`` (the governor's reasons, when a new set of them applies), ``log/events`` (skill
  changes, events, subgoals and faults).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

RECORDING_NAME = "flight.rrd"
APPLICATION_ID = "i2s-flight"
TIMELINE = "sim_time"
CAMERA_EVERY = 3
"""One camera frame in this many goes into the recording (10 Hz of the 30 Hz stream)."""
CAMERA_MAX_PX = 128
"""... downsampled (by whole factors) to at most this many pixels on its long side, and
stored raw: Rerun's web viewer shows a live stream of raw images, where a live stream of
JPEGs stays a spinner (it re-decodes each new frame). 256x256 at 30 Hz: 128x128 at 10 Hz,
about 0.5 MB per second of flight before the file's LZ4."""
TRAJECTORY_EVERY_S = 0.5
"""The estimated trajectory's line is re-logged at most this often (sim time): each log
carries the whole line so far, so the viewer shows the path up to the time cursor."""

_DRONE_AXES = (
    ("forward_m_s", "v_level_frd_m_s", 0),
    ("right_m_s", "v_level_frd_m_s", 1),
    ("down_m_s", "v_level_frd_m_s", 2),
    ("yaw_rate_rad_s", "yaw_rate_rad_s", None),
)
_ARM_AXES = tuple(
    (f"{key[0]}_cam_{axis}_{'m_s' if key[0] == 'v' else 'rad_s'}", key, k)
    for key in ("v_cam_m_s", "w_cam_rad_s")
    for k, axis in enumerate("xyz")
)


def _xyzw(q_wxyz: Any) -> list[float]:
    w, x, y, z = (float(v) for v in q_wxyz)
    return [x, y, z, w]


def _rr() -> Any:
    try:
        import rerun as rr
    except ImportError as e:  # pragma: no cover - depends on the environment
        raise ImportError(
            "a flight recording needs rerun-sdk: pip install 'i2s-flight[view]'"
        ) from e
    return rr


def _float(x: Any) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def _axis_value(cmd: Any, key: str, k: int | None) -> float:
    if not isinstance(cmd, Mapping):
        return math.nan
    v = cmd.get(key)
    if k is None:
        return _float(v)
    return _float(v[k]) if isinstance(v, list | tuple) and len(v) > k else math.nan


def downsample(rgb: np.ndarray, max_px: int = CAMERA_MAX_PX) -> np.ndarray:
    """Every n-th pixel (the smallest whole n that brings the long side to ``max_px`` or
    less): cheap, and a servo's view needs no filtering to be recognisable."""
    img = np.asarray(rgb)
    n = max(1, math.ceil(max(img.shape[:2]) / max_px))
    return np.ascontiguousarray(img[::n, ::n]) if n > 1 else img


def door_boxes(door: Mapping[str, Any], wall_w_m: float = 6.0, wall_h_m: float = 3.0) -> Any:
    """The door's wall as three boxes around the opening (left, right, above), in NED.

    ``door``: the world record's ``door`` (``center_ned_m``, ``width_m``, ``height_m``,
    ``wall_thickness_m``, ``normal_ned``). Returns ``(centers, half_sizes, yaw_rad)``: box
    axes are (normal, lateral, down), turned by ``yaw_rad`` about NED down."""
    c = np.asarray(door["center_ned_m"], dtype=np.float64).reshape(3)
    n = np.asarray(door.get("normal_ned", [1.0, 0.0, 0.0]), dtype=np.float64).reshape(3)
    n = n / np.linalg.norm(n)
    lat = np.cross(np.array([0.0, 0.0, 1.0]), n)
    lat = lat / np.linalg.norm(lat)
    w, h, t = float(door["width_m"]), float(door["height_m"]), float(door["wall_thickness_m"])
    side_w = max((wall_w_m - w) / 2.0, 0.1)
    floor_z = c[2] + h / 2.0  # the opening reaches the floor
    top_h = max(wall_h_m - h, 0.1)
    down = np.array([0.0, 0.0, 1.0])
    centers = [
        c + lat * (w / 2.0 + side_w / 2.0) + down * (floor_z - wall_h_m / 2.0 - c[2]),
        c - lat * (w / 2.0 + side_w / 2.0) + down * (floor_z - wall_h_m / 2.0 - c[2]),
        c + down * (floor_z - h - top_h / 2.0 - c[2]),
    ]
    half = [
        (t / 2.0, side_w / 2.0, wall_h_m / 2.0),
        (t / 2.0, side_w / 2.0, wall_h_m / 2.0),
        (t / 2.0, w / 2.0, top_h / 2.0),
    ]
    return np.array(centers), np.array(half), float(math.atan2(n[1], n[0]))


def blueprint() -> Any:
    """The viewer's layout: the camera (left half, top) over the subgoal and the reached
    view; the 3D scene and the signals on the right; the logs at the bottom right."""
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin="camera/image", name="camera"),
                rrb.Horizontal(
                    rrb.Spatial2DView(origin="foresight/subgoal", name="subgoal (imagined)"),
                    rrb.Spatial2DView(origin="foresight/reached", name="reached view"),
                ),
                row_shares=[2, 1],
            ),
            rrb.Vertical(
                rrb.Spatial3DView(origin="world", name="trajectory (NED)"),
                rrb.TimeSeriesView(origin="signals/setpoint", name="setpoints: requested vs sent"),
                rrb.Horizontal(
                    rrb.TimeSeriesView(
                        origin="signals",
                        contents=["signals/photometric_error"],
                        name="photometric error",
                    ),
                    rrb.TimeSeriesView(
                        origin="signals",
                        contents=["signals/speeds"],
                        name="speeds",
                    ),
                ),
                rrb.TextLogView(origin="log", name="governor, skills, faults"),
            ),
            column_shares=[1, 1],
        ),
        collapse_panels=True,
    )


class FlightRecording:
    """Writes a flight's streams into one Rerun recording stream.

    ``sinks``: where the data goes (``rr.FileSink``, a relay server); the caller owns the
    stream's lifetime through :meth:`flush` and :meth:`close`. Not thread-safe: one thread
    feeds it (the live recorder's worker, or a replay)."""

    def __init__(self, sinks: Iterable[Any], *, recording_id: str | None = None) -> None:
        rr = _rr()
        self.rr = rr
        self.stream = rr.RecordingStream(APPLICATION_ID, recording_id=recording_id)
        # One timeline: sim time. The wall-clock log_time and log_tick would be a second
        # and a third axis that no other stream shares.
        self.stream.set_log_time_enabled(False)
        self.stream.set_log_tick_enabled(False)
        self.stream.set_sinks(*sinks, default_blueprint=blueprint())
        self._trajectory: list[list[float]] = []
        self._trajectory_logged_s = -math.inf
        self._reasons: tuple[str, ...] = ()
        self._axes: tuple[tuple[str, str, int | None], ...] | None = None
        self._speeds_named = False
        self.counts: dict[str, int] = {}
        self.stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_DOWN, static=True)
        self.stream.log(
            "world/vehicle/body",
            rr.Boxes3D(half_sizes=[(0.15, 0.15, 0.05)], colors=[(40, 120, 220)]),
            static=True,
        )

    # ------------------------------------------------------------------ time

    def _at(self, t_s: float) -> bool:
        if not math.isfinite(t_s):
            return False
        self.stream.set_time(TIMELINE, duration=float(t_s))
        return True

    def _count(self, what: str) -> None:
        self.counts[what] = self.counts.get(what, 0) + 1

    # ------------------------------------------------------------------ records

    def record(self, record: Mapping[str, Any]) -> None:
        """One flight log record (as :meth:`FlightLog.write` returns it)."""
        kind = record.get("kind")
        if not self._at(_float(record.get("t_s"))):
            return
        handler = getattr(self, f"_record_{kind}", None)
        if handler is not None:
            handler(record)
            self._count(str(kind))

    def _record_setpoint(self, r: Mapping[str, Any]) -> None:
        rr = self.rr
        if self._axes is None:
            sent = r.get("sent")
            self._axes = (
                _ARM_AXES if isinstance(sent, Mapping) and "v_cam_m_s" in sent else _DRONE_AXES
            )
            for which in ("requested", "sent"):
                names = [f"{which} {name}" for name, _, _ in self._axes]
                self.stream.log(
                    f"signals/setpoint/{which}", rr.SeriesLines(names=names), static=True
                )
        # One log per command, its axes as the entity's series: a log call per axis would
        # cost the worker (and the GIL it shares with the loop) four times as much.
        for which in ("requested", "sent"):
            values = [_axis_value(r.get(which), key, k) for _, key, k in self._axes]
            self.stream.log(f"signals/setpoint/{which}", rr.Scalars(values))
        # The governor's reasons when a new set of them starts to apply (each clipped
        # setpoint's reasons stay in the JSONL): a slew that comes and goes every other
        # setpoint would bury the log otherwise.
        reasons = tuple(str(x) for x in r.get("reasons") or ())
        if reasons and reasons != self._reasons:
            self.stream.log("log/governor", rr.TextLog(", ".join(reasons), level="WARN"))
        if reasons:
            self._reasons = reasons

    def _record_telemetry(self, r: Mapping[str, Any]) -> None:
        rr = self.rr
        p = r.get("p_ned_m")
        if isinstance(p, list) and len(p) == 3:  # the drone
            p_ned_m = [_float(v) for v in p]
            yaw_rad = _float(r.get("yaw_rad"))
            if not all(math.isfinite(v) for v in p_ned_m):
                return
            rot = rr.RotationAxisAngle(
                axis=(0, 0, 1), radians=yaw_rad if math.isfinite(yaw_rad) else 0.0
            )
            self.stream.log("world/vehicle", rr.Transform3D(translation=p_ned_m, rotation=rot))
            self._trajectory_point(p_ned_m, _float(r.get("t_s")))
            return
        T = r.get("T_base_cam")  # the arm: the wrist camera in the base frame
        if isinstance(T, list) and len(T) == 4:
            M = np.asarray(T, dtype=np.float64)
            if M.shape == (4, 4) and np.all(np.isfinite(M)):
                self.stream.log(
                    "world/vehicle", rr.Transform3D(translation=M[:3, 3], mat3x3=M[:3, :3])
                )
                self._trajectory_point([float(v) for v in M[:3, 3]], _float(r.get("t_s")))

    def _trajectory_point(self, p: list[float], t_s: float) -> None:
        if not self._trajectory or math.dist(self._trajectory[-1], p) > 0.01:
            self._trajectory.append(p)
        if t_s - self._trajectory_logged_s >= TRAJECTORY_EVERY_S and len(self._trajectory) > 1:
            self._trajectory_logged_s = t_s
            self.stream.log(
                "world/trajectory/estimated",
                self.rr.LineStrips3D([self._trajectory], colors=[(40, 120, 220)], radii=0.02),
            )

    def _record_servo(self, r: Mapping[str, Any]) -> None:
        rr = self.rr
        if not self._speeds_named:
            self._speeds_named = True
            names = ["speed_m_s", "rot_speed_rad_s"]
            self.stream.log("signals/speeds", rr.SeriesLines(names=names), static=True)
        for key in ("photometric_error", "subgoal"):
            v = _float(r.get(key))
            if math.isfinite(v):
                self.stream.log(f"signals/{key}", rr.Scalars(v))
        speeds = [_float(r.get("speed_m_s")), _float(r.get("rot_speed_rad_s"))]
        self.stream.log("signals/speeds", rr.Scalars(speeds))

    def _record_subgoal(self, r: Mapping[str, Any]) -> None:
        diff = _float(r.get("difference"))
        self._text(
            f"subgoal {r.get('subgoal')} imagined ({r.get('source', '?')}), "
            f"differs by {diff:.0f} from the last",
            "INFO",
        )

    def _record_skill(self, r: Mapping[str, Any]) -> None:
        status = str(r.get("status", ""))
        level = "WARN" if status in ("failed", "aborted", "timeout", "error") else "INFO"
        detail = r.get("detail") or r.get("message") or ""
        self._text(f"skill {r.get('name')}: {status}{f' ({detail})' if detail else ''}", level)

    def _record_event(self, r: Mapping[str, Any]) -> None:
        self._text(str(r.get("message", "")), "DEBUG")
        world = r.get("world")
        if isinstance(world, Mapping) and isinstance(world.get("objects"), list):
            self.arm_scene(world)  # an arm mission's "connected" event: the simulator's scene

    def arm_scene(self, world: Mapping[str, Any]) -> None:
        """The arm simulator's scene (its ``world`` query, in the base frame): each object
        as a box of its size (static), and the pre-grasp camera pose as a point."""
        rr = self.rr
        # The arm's base frame has z up (the drone's world is NED, z down).
        self.stream.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        objects = [o for o in world.get("objects", []) if isinstance(o, Mapping)]
        try:
            centers = [[float(v) for v in o["p_m"]] for o in objects]
            half = [[float(v) / 2.0 for v in o["size_m"]] for o in objects]
            quats = [rr.Quaternion(xyzw=_xyzw(o.get("q_wxyz", (1, 0, 0, 0)))) for o in objects]
            colors = [[int(255 * float(c)) for c in o.get("rgb", (0.6, 0.6, 0.6))] for o in objects]
        except (KeyError, TypeError, ValueError):
            return
        if objects:
            labels = [str(o.get("name", "")) for o in objects]
            self.stream.log(
                "world/scene",
                rr.Boxes3D(
                    centers=centers,
                    half_sizes=half,
                    quaternions=quats,
                    colors=colors,
                    labels=labels,
                    fill_mode="solid",
                ),
                static=True,
            )
            self._count("scene")
        goal = world.get("T_base_cam_goal")
        if isinstance(goal, list) and len(goal) == 16:
            p = [float(goal[3]), float(goal[7]), float(goal[11])]  # row-major 4x4
            self.stream.log(
                "world/goal_camera",
                rr.Points3D([p], colors=[(40, 200, 80)], radii=0.01, labels=["pre-grasp"]),
                static=True,
            )

    def _record_fault(self, r: Mapping[str, Any]) -> None:
        error = r.get("error")
        self._text(f"FAULT {r.get('message', '')}{f': {error}' if error else ''}", "ERROR")

    def _text(self, text: str, level: str) -> None:
        self.stream.log("log/events", self.rr.TextLog(text, level=level))

    # ------------------------------------------------------------------ images

    def camera(self, rgb: np.ndarray, t_s: float, *, pose_true: Any = None) -> None:
        """One camera frame (already picked: the caller keeps every k-th)."""
        if not self._at(t_s):
            return
        self.stream.log("camera/image", self.rr.Image(downsample(rgb)))
        self._count("camera")
        if pose_true is not None:  # the SITL's privileged frames carry the true camera pose
            self.stream.log(
                "world/camera_true",
                self.rr.Points3D(
                    [np.asarray(pose_true.p_m, dtype=np.float64)],
                    colors=[(220, 60, 40)],
                    radii=0.03,
                ),
            )

    def image(
        self, which: str, t_s: float, *, rgb: np.ndarray | None = None, path: Path | None = None
    ) -> None:
        """A subgoal or a reached view (``which``: ``subgoal`` or ``reached``), from the
        array or from its PNG in the run folder; downsampled as the camera is, and raw for
        the same reason (a live view shows them)."""
        if not self._at(t_s):
            return
        if rgb is None and path is not None and path.is_file():
            import cv2

            bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
            rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB) if bgr is not None else None
        if rgb is None:
            return
        self.stream.log(f"foresight/{which}", self.rr.Image(downsample(rgb)))
        self._count(f"{which}_image")

    # ------------------------------------------------------------------ the world

    def world(self, judge: Mapping[str, Any]) -> None:
        """The SITL judge's record (``judge.json``): the door as boxes (static) and the true
        trajectory (``trajectory_true_ned``: ``[t_s, n, e, d]`` rows) on the timeline."""
        rr = self.rr
        door = (judge.get("world") or {}).get("door")
        if isinstance(door, Mapping):
            centers, half, yaw = door_boxes(door)
            self.stream.log(
                "world/door",
                rr.Boxes3D(
                    centers=centers,
                    half_sizes=half,
                    rotation_axis_angles=[rr.RotationAxisAngle(axis=(0, 0, 1), radians=yaw)] * 3,
                    colors=[(150, 150, 150)],
                    fill_mode="solid",
                ),
                static=True,
            )
        rows = judge.get("trajectory_true_ned") or []
        points: list[list[float]] = []
        for row in rows:
            if not (isinstance(row, list) and len(row) == 4):
                continue
            t_s, *p = (_float(v) for v in row)
            points.append(p)
            if len(points) > 1 and self._at(t_s):
                self.stream.log(
                    "world/trajectory/true",
                    rr.LineStrips3D([points], colors=[(220, 60, 40)], radii=0.02),
                )
        if points:
            self._count("true_trajectory")

    # ------------------------------------------------------------------ lifetime

    def flush(self, timeout_s: float = 2.0) -> None:
        """Hand what is batched to the sinks and wait for them (the file: in the OS)."""
        self.stream.flush(timeout_sec=timeout_s)

    def close(self) -> None:
        self.stream.flush(timeout_sec=10.0)
        self.stream.disconnect()


def file_sink(path: Path) -> Any:
    return _rr().FileSink(str(path))


def read_judge(run_dir: Path) -> dict[str, Any] | None:
    path = run_dir / "judge.json"
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return data if isinstance(data, dict) else None


def record_run(run_dir: Path, sinks: Iterable[Any]) -> dict[str, int]:
    """Replay a finished (or killed) run folder into ``sinks``: its log's records in order,
    each subgoal image at its ``subgoal`` record and each reached view at the next subgoal
    (or the skill's end), and the judge's world. Returns what was logged, by kind."""
    from i2s_flight.app.flightlog import iter_log

    rec = FlightRecording(sinks)
    images = run_dir / "images"
    pending_reached: int | None = None
    last_t = 0.0
    for r in iter_log(run_dir / "flight.jsonl"):
        t_s = _float(r.get("t_s"))
        last_t = t_s if math.isfinite(t_s) else last_t
        kind = r.get("kind")
        ends_servo = kind == "subgoal" or (kind == "skill" and r.get("status") != "start")
        if ends_servo and pending_reached is not None:
            # The reached view of the previous subgoal was saved before this record.
            rec.image("reached", t_s, path=images / "reached" / f"{pending_reached:03d}.png")
            pending_reached = None
        rec.record(r)
        if kind == "subgoal":
            k = int(_float(r.get("subgoal")))
            rec.image("subgoal", t_s, path=images / "subgoals" / f"{k:03d}.png")
            pending_reached = k
    if pending_reached is not None:
        rec.image("reached", last_t, path=images / "reached" / f"{pending_reached:03d}.png")
    judge = read_judge(run_dir)
    if judge is not None:
        rec.world(judge)
    rec.close()
    return dict(rec.counts)
