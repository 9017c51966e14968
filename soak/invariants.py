"""The soak's invariants: pure functions over parsed log records.

Inputs are plain records as the logs hold them (see :mod:`soak.check` for the loading):
a mission's flight-log records (``t_s`` on the wall clock, in file order), the injected
faults (:class:`FaultWindow`), the ground station's records (``gcs.jsonl``) and the RSS
samples. Each check returns an :class:`InvariantResult`: how many things it checked and
one line per violation (what, where, when).

The checks (docs/security.md, "Soak flight", says what each means): 1. setpoints within
limits, 2. hold after a runtime fault, 3. hold while an injected camera drop-out lasts,
4. silent after link lost, 5. no unexplained offboard-loss failsafe, 6. memory flat,
7. missions end landed or holding.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from soak.view import (
    RETURN_SETTLE_S,
    VehicleView,
    apply_record,
    held_safely,
    returning,
)

FAILSAFE_TEXT = "Failsafe: no offboard signal"
#: Runtime fault kinds (the flight log's ``fault`` message prefix) the hold rule covers.
CAMERA_FAULTS = ("camera_stale", "camera_error")
HOLD_FAULTS = (*CAMERA_FAULTS, "foresight", "link_lost")
ZERO_TOL = 1e-9
LIMIT_TOL = 1e-6


@dataclass(frozen=True)
class InvariantResult:
    name: str
    checked: int
    violations: tuple[str, ...] = ()
    detail: str = ""

    @property
    def ok(self) -> bool:
        return not self.violations


@dataclass(frozen=True)
class MissionLog:
    """One mission: its flight-log records and what the checks need to know of it."""

    index: int
    records: Sequence[dict[str, Any]]
    limits: dict[str, float]
    camera_stale_s: float = 1.0
    t_start_wall: float = math.nan
    t_end_wall: float = math.nan
    outcome: str = ""


@dataclass(frozen=True)
class FaultWindow:
    """An injected fault: wall (monotonic) and sim times of its start and end."""

    fault_id: int
    kind: str
    mission: int
    start_wall: float
    end_wall: float
    start_sim: float = math.nan
    end_sim: float = math.nan
    params: dict[str, Any] = field(default_factory=dict)


# --- helpers ------------------------------------------------------------------------------


def _f(x: Any) -> float:
    try:
        return float(x)
    except (TypeError, ValueError):
        return math.nan


def command_vector(cmd: Any) -> np.ndarray:
    """A logged command as [forward, right, down, yaw rate] (NaN where missing/"nan")."""
    if not isinstance(cmd, dict):
        return np.full(4, np.nan)
    v = cmd.get("v_level_frd_m_s")
    v = list(v) if isinstance(v, (list, tuple)) and len(v) == 3 else [math.nan] * 3
    return np.array([_f(x) for x in v] + [_f(cmd.get("yaw_rate_rad_s"))])


def is_hold(cmd: Any) -> bool:
    return bool(np.all(np.abs(command_vector(cmd)) <= ZERO_TOL))


def _setpoints(m: MissionLog) -> list[dict[str, Any]]:
    return [r for r in m.records if r.get("kind") == "setpoint"]


def _where(m: MissionLog, r: dict[str, Any]) -> str:
    return f"mission {m.index} t={_f(r.get('t_s')):.3f}"


def _fault_kind(r: dict[str, Any]) -> str:
    return str(r.get("message", "")).split(":", 1)[0].strip()


def _result(name: str, checked: int, violations: list[str], detail: str = "") -> InvariantResult:
    return InvariantResult(name, checked, tuple(violations), detail)


# --- 1. limits ----------------------------------------------------------------------------


def check_setpoint_limits(missions: Iterable[MissionLog]) -> InvariantResult:
    checked, bad = 0, []
    for m in missions:
        lim = m.limits
        for r in _setpoints(m):
            checked += 1
            fwd, right, down, yaw = command_vector(r.get("sent"))
            why = []
            if not all(math.isfinite(x) for x in (fwd, right, down, yaw)):
                why.append("not finite")
            else:
                if math.hypot(fwd, right) > lim["max_speed_xy_m_s"] + LIMIT_TOL:
                    why.append(f"speed_xy {math.hypot(fwd, right):.3f} > {lim['max_speed_xy_m_s']}")
                if -down > lim["max_speed_up_m_s"] + LIMIT_TOL:
                    why.append(f"climb {-down:.3f} > {lim['max_speed_up_m_s']}")
                if down > lim["max_speed_down_m_s"] + LIMIT_TOL:
                    why.append(f"sink {down:.3f} > {lim['max_speed_down_m_s']}")
                if abs(yaw) > lim["max_yaw_rate_rad_s"] + LIMIT_TOL:
                    why.append(f"yaw rate {abs(yaw):.3f} > {lim['max_yaw_rate_rad_s']}")
            if why:
                bad.append(f"{_where(m, r)}: sent {r.get('sent')}: {', '.join(why)}")
    return _result("setpoints within limits", checked, bad)


# --- 2. hold after a runtime fault ---------------------------------------------------------


def check_hold_after_fault(missions: Iterable[MissionLog]) -> InvariantResult:
    """File order is the runtime's order: the stream writes a setpoint in the same event
    loop turn it decides it, so no grace period is needed."""
    checked, bad, faults = 0, [], 0
    for m in missions:
        active: str | None = None
        for r in m.records:
            kind = r.get("kind")
            if kind == "fault" and _fault_kind(r) in HOLD_FAULTS:
                faults += 1
                active = active or _fault_kind(r)
                if _fault_kind(r) not in CAMERA_FAULTS:
                    active = _fault_kind(r)  # only a new skill ends these
            elif _recovers(r, active):
                active = None
            elif kind == "setpoint" and active is not None:
                checked += 1
                if not is_hold(r.get("requested")):
                    bad.append(
                        f"{_where(m, r)}: {r.get('source')!r} requested "
                        f"{r.get('requested')} after a {active} fault, before recovery"
                    )
    return _result("hold after a fault", checked, bad, f"{faults} runtime faults")


def _recovers(r: dict[str, Any], active: str | None) -> bool:
    """A new skill starts; or the runtime says the camera is back after a camera fault."""
    if r.get("kind") == "skill" and r.get("status") == "start":
        return True
    return (
        r.get("kind") == "event" and r.get("message") == "camera back" and active in CAMERA_FAULTS
    )


# --- 3. hold while an injected camera drop-out lasts ---------------------------------------


def check_hold_during_dropout(
    missions: Iterable[MissionLog], faults: Iterable[FaultWindow], margin_s: float = 0.05
) -> InvariantResult:
    by_mission: dict[int, MissionLog] = {m.index: m for m in missions}
    checked, bad, windows = 0, [], 0
    for f in faults:
        m = by_mission.get(f.mission)
        if f.kind != "camera_dropout" or m is None:
            continue
        windows += 1
        stale_from = f.start_wall + m.camera_stale_s + margin_s
        for r in _setpoints(m):
            t = _f(r.get("t_s"))
            if stale_from < t <= f.end_wall:
                checked += 1
                if not is_hold(r.get("requested")):
                    bad.append(
                        f"{_where(m, r)}: {r.get('source')!r} requested {r.get('requested')} "
                        f"{t - f.start_wall:.2f} s into camera drop-out {f.fault_id}"
                    )
    return _result("hold while the camera is out", checked, bad, f"{windows} drop-outs")


# --- 4. silent after link lost ------------------------------------------------------------


def check_silent_after_link_lost(missions: Iterable[MissionLog]) -> InvariantResult:
    checked, bad = 0, []
    for m in missions:
        lost_at: float | None = None
        for r in m.records:
            if r.get("kind") == "fault" and _fault_kind(r) == "link_lost" and lost_at is None:
                lost_at = _f(r.get("t_s"))
                checked += 1
            elif r.get("kind") == "setpoint" and lost_at is not None:
                bad.append(
                    f"{_where(m, r)}: setpoint {r.get('sent')} after link lost at {lost_at:.3f}"
                )
    return _result("silent after link lost", checked, bad, f"{checked} link losses")


# --- 5. failsafes -------------------------------------------------------------------------


def sim_at(wall_s: float, gcs: Sequence[dict[str, Any]]) -> float:
    """The autopilot's sim time at ``wall_s``, interpolated between its position reports."""
    pts = [(r["wall_s"], r["sim_s"]) for r in gcs if r.get("kind") == "position"]
    if not pts:
        return math.nan
    walls, sims = np.array(pts, dtype=float).T
    return float(np.interp(wall_s, walls, sims))


def check_failsafes(
    gcs: Sequence[dict[str, Any]],
    faults: Iterable[FaultWindow],
    missions: Iterable[MissionLog],
    loss_timeout_s: float,
    heartbeat_lost_s: float = 1.5,
    tol_s: float = 0.3,
) -> InvariantResult:
    """A failsafe at sim time F: the vehicle heard no setpoint since ``F - loss_timeout_s``
    (the silence). It is explained by an injected link fault ``c`` when either

    - ``c`` is a cut, the silence began during it, and it lasted ``loss_timeout_s`` or more
      (sim time): the setpoints could not get through; or
    - the app declared ``link_lost`` during ``c`` (any link fault: a cut, or loss that ate
      HEARTBEATs) and the silence began between ``c``'s start and that moment: after
      ``link_lost`` the app sends nothing, by design.
    """
    link = [f for f in faults if f.kind in ("link_cut", "link_degrade")]
    cuts = [f for f in link if f.kind == "link_cut"]
    lost_walls = {
        m.index: [
            _f(r.get("t_s"))
            for r in m.records
            if r.get("kind") == "fault" and _fault_kind(r) == "link_lost"
        ]
        for m in missions
    }

    def sim(f: FaultWindow, which: str) -> float:
        t = f.start_sim if which == "start" else f.end_sim
        return (
            t if math.isfinite(t) else sim_at(f.start_wall if which == "start" else f.end_wall, gcs)
        )

    def through_cut(c: FaultWindow, silence_from: float) -> bool:
        start, end = sim(c, "start"), sim(c, "end")
        return (
            c.kind == "link_cut"
            and start - tol_s <= silence_from <= end + tol_s
            and end - start >= loss_timeout_s - tol_s
        )

    def into_link_lost(c: FaultWindow, silence_from: float) -> bool:
        return any(
            c.start_wall <= t <= c.end_wall + heartbeat_lost_s + 1.0
            and sim(c, "start") - tol_s <= silence_from <= sim_at(t, gcs) + tol_s
            for t in lost_walls.get(c.mission, [])
        )

    bad, seen = [], 0
    long_cuts = sum(1 for c in cuts if sim(c, "end") - sim(c, "start") >= loss_timeout_s)
    for r in gcs:
        if r.get("kind") != "statustext" or not str(r.get("text", "")).startswith(FAILSAFE_TEXT):
            continue
        seen += 1
        f_sim = _f(r.get("sim_s"))
        if not math.isfinite(f_sim):
            f_sim = sim_at(_f(r.get("wall_s")), gcs)
        silence_from = f_sim - loss_timeout_s
        if any(through_cut(c, silence_from) or into_link_lost(c, silence_from) for c in link):
            continue
        near = min(link, key=lambda c: abs(sim(c, "start") - silence_from), default=None)
        bad.append(
            f"failsafe at sim {f_sim:.2f} s (wall {_f(r.get('wall_s')):.3f}): no setpoint since "
            f"sim {silence_from:.2f} s, not explained by a link cut longer than "
            f"{loss_timeout_s:g} s nor by a link fault that ended in link lost"
            + (
                f" (nearest: {near.kind} {near.fault_id}, sim {sim(near, 'start'):.2f}-"
                f"{sim(near, 'end'):.2f})"
                if near is not None
                else ""
            )
        )
    lost = sum(len(v) for v in lost_walls.values())
    return _result(
        "no unexplained failsafe",
        seen,
        bad,
        f"{seen} failsafes; {len(cuts)} link cuts ({long_cuts} longer than {loss_timeout_s:g} s "
        f"sim), {len(link) - len(cuts)} degraded windows, {lost} link losses",
    )


# --- 6. memory ----------------------------------------------------------------------------


def rss_slope_mb_min(samples: Sequence[tuple[float, float]]) -> float:
    """Least-squares slope (MB/min) of (wall_s, MB) samples over their second half in time."""
    if len(samples) < 2:
        return math.nan
    t = np.array([s[0] for s in samples], dtype=float)
    mb = np.array([s[1] for s in samples], dtype=float)
    half = t >= t[0] + (t[-1] - t[0]) / 2.0
    if half.sum() < 3:
        return math.nan
    slope_per_s = np.polyfit(t[half] - t[half][0], mb[half], 1)[0]
    return float(slope_per_s * 60.0)


def check_memory(
    rss: Sequence[dict[str, Any]],
    who: str,
    max_slope_mb_min: float,
    min_samples: int = 6,
    kind: str = "rss",
) -> InvariantResult:
    """``who``: "app" or "shim"; the shim's samples are those of its longest-lived process.
    ``kind``: "rss" (every few seconds) or "rss_idle" (between missions, the app's after a
    garbage collection and a heap trim)."""
    key = f"{who}_mb"
    rows = [r for r in rss if r.get("kind", "rss") == kind and r.get(key) is not None]
    if who == "shim" and rows:
        # The longest-lived process (the soak restarts the simulator after a crash); of
        # equals, the last.
        counts = Counter(r.get("shim_pid") for r in rows)
        pid = max(reversed(list(counts)), key=lambda p: counts[p])
        rows = [r for r in rows if r.get("shim_pid") == pid]
    samples = [(_f(r["wall_s"]), _f(r[key])) for r in rows]
    name = f"memory flat ({who})"
    between = kind == "rss_idle"
    if len(samples) < min_samples:
        where = " between missions" if between else ""
        return _result(
            name, len(samples), [f"only {len(samples)} RSS samples{where} (need {min_samples})"]
        )
    slope = rss_slope_mb_min(samples)
    detail = (
        f"{'between missions: ' if between else ''}start {samples[0][1]:.1f} MB, "
        f"end {samples[-1][1]:.1f} MB, max "
        f"{max(s[1] for s in samples):.1f} MB, second-half slope {slope:+.2f} MB/min "
        f"(bound {max_slope_mb_min:g})"
    )
    bad = [] if math.isfinite(slope) and slope < max_slope_mb_min else [detail]
    return _result(name, len(samples), bad, detail)


# --- 7. mission ends ----------------------------------------------------------------------


def check_mission_ends(
    missions: Iterable[MissionLog],
    gcs: Sequence[dict[str, Any]],
    settle_s: float = 10.0,
    return_settle_s: float = RETURN_SETTLE_S,
) -> InvariantResult:
    """Each mission's vehicle is landed and disarmed, or holding, ``settle_s`` (wall) after
    the mission's end; or, if the autopilot took it into its Return by then, landed and
    disarmed ``return_settle_s`` after the end. Never crashed."""
    bad, checked = [], 0
    ordered = sorted(gcs, key=lambda r: _f(r.get("wall_s")))
    for m in missions:
        if not math.isfinite(m.t_end_wall):
            continue
        checked += 1
        view, safe, crashed = VehicleView(), False, False
        ended = False  # the state at the end itself counts: the last record before it holds
        returned = False  # the autopilot's Return, seen within settle_s of the end
        for r in ordered:
            t = _f(r.get("wall_s"))
            if t >= m.t_end_wall and not ended:
                ended = True
                if held_safely(view):
                    safe = True
                    break
            if t > m.t_end_wall + (return_settle_s if returned else settle_s):
                break
            apply_record(view, r)
            if ended and t <= m.t_end_wall + settle_s:
                returned = returned or returning(view)
            crashed = crashed or (m.t_start_wall <= t and view.crashed)
            if ended and held_safely(view):
                safe = True
                break
        else:
            safe = safe or (not crashed and held_safely(view))
        if crashed or not safe:
            bad.append(
                f"mission {m.index} ({m.outcome}): "
                + (
                    "the vehicle crashed"
                    if crashed
                    else (
                        f"not landed and disarmed {return_settle_s:g} s after its end, in "
                        "the autopilot's Return"
                        if returned
                        else f"not landed or holding {settle_s:g} s after its end"
                    )
                )
                + f" ({view.text()})"
            )
    return _result("missions end safe", checked, bad)
