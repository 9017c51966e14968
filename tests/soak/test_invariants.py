"""The invariant checker catches each violation it is there for, in hand-built logs, and
passes the same logs without it; the folder loader and the report read real files."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from soak.check import check_folder, format_report
from soak.invariants import (
    FaultWindow,
    MissionLog,
    check_failsafes,
    check_hold_after_fault,
    check_hold_during_dropout,
    check_memory,
    check_mission_ends,
    check_setpoint_limits,
    check_silent_after_link_lost,
    rss_slope_mb_min,
)

LIMITS = {
    "max_speed_xy_m_s": 0.5,
    "max_speed_up_m_s": 0.5,
    "max_speed_down_m_s": 0.5,
    "max_yaw_rate_rad_s": 0.8,
}
SERVO = (0.3, 0.0, 0.0, 0.1)
HOLD = (0.0, 0.0, 0.0, 0.0)


def cmd(v: tuple[float, float, float, float]) -> dict[str, Any]:
    return {"v_level_frd_m_s": [*v[:3]], "yaw_rate_rad_s": v[3]}


def sp(t: float, req: tuple = SERVO, sent: tuple | None = None, source: str = "servo") -> dict:
    return {
        "t_s": t,
        "kind": "setpoint",
        "requested": cmd(req),
        "sent": cmd(sent if sent is not None else req),
        "reasons": [],
        "clipped": False,
        "source": source,
    }


def hold(t: float, source: str = "camera_stale") -> dict:
    return sp(t, HOLD, source=source)


def fault(t: float, message: str) -> dict:
    return {"t_s": t, "kind": "fault", "message": message}


def event(t: float, message: str) -> dict:
    return {"t_s": t, "kind": "event", "message": message}


def skill(t: float, name: str, status: str = "start") -> dict:
    return {"t_s": t, "kind": "skill", "name": name, "status": status}


def mission(records: list[dict], index: int = 0, **kw: Any) -> MissionLog:
    return MissionLog(index=index, records=records, limits=LIMITS, **kw)


# --- 1. limits ---------------------------------------------------------------------------


def test_setpoints_within_limits_pass() -> None:
    r = check_setpoint_limits([mission([sp(0.0), sp(0.05, (0.3, 0.39, -0.5, -0.8))])])
    assert r.ok and r.checked == 2


@pytest.mark.parametrize(
    ("sent", "why"),
    [
        ((0.4, 0.4, 0.0, 0.0), "speed_xy"),
        ((0.0, 0.0, -0.6, 0.0), "climb"),
        ((0.0, 0.0, 0.6, 0.0), "sink"),
        ((0.0, 0.0, 0.0, -0.9), "yaw rate"),
        ((math.nan, 0.0, 0.0, 0.0), "not finite"),
    ],
)
def test_setpoint_outside_a_limit_is_caught(sent: tuple, why: str) -> None:
    records = [sp(0.0), sp(0.05, SERVO, sent), sp(0.1)]
    r = check_setpoint_limits([mission(records)])
    assert not r.ok and r.checked == 3
    assert len(r.violations) == 1 and why in r.violations[0] and "t=0.050" in r.violations[0]


def test_setpoint_logged_as_a_nan_string_is_caught() -> None:
    bad = sp(0.0)
    bad["sent"]["v_level_frd_m_s"][0] = "nan"  # how the flight log writes a NaN
    assert not check_setpoint_limits([mission([bad])]).ok


# --- 2. hold after a runtime fault -------------------------------------------------------


def test_servo_command_after_camera_fault_is_caught() -> None:
    records = [sp(1.0), fault(1.1, "camera_stale: no frame for 1.02 s"), hold(1.15), sp(1.2)]
    r = check_hold_after_fault([mission(records)])
    assert not r.ok and r.checked == 2 and "camera_stale" in r.violations[0]


def test_camera_back_or_a_new_skill_ends_the_hold() -> None:
    records = [
        fault(1.0, "camera_stale: no frame"),
        hold(1.05),
        event(1.3, "camera back"),
        sp(1.35),  # the runtime recovered: fresh commands are fine
        fault(2.0, "foresight: no subgoal within 4.0 s"),
        hold(2.05, "skill_hold"),
        skill(2.5, "land"),
        sp(2.6),
    ]
    r = check_hold_after_fault([mission(records)])
    assert r.ok, r.violations
    assert r.checked == 2


def test_camera_back_does_not_end_a_foresight_or_link_fault() -> None:
    for message in ("foresight: no subgoal", "link_lost: no autopilot HEARTBEAT for 1.6 s"):
        records = [fault(1.0, message), hold(1.1), event(1.2, "camera back"), sp(1.3)]
        assert not check_hold_after_fault([mission(records)]).ok, message


def test_controller_faults_are_not_hold_faults() -> None:
    # One failed controller step holds for that step and servoing goes on, by design.
    records = [fault(1.0, "controller: non-finite twist"), hold(1.05, "skill_hold"), sp(1.1)]
    r = check_hold_after_fault([mission(records)])
    assert r.ok and r.checked == 0


# --- 3. hold while the camera is out ------------------------------------------------------


def test_command_from_a_stale_frame_during_a_dropout_is_caught() -> None:
    dropout = FaultWindow(0, "camera_dropout", 0, start_wall=10.0, end_wall=12.0)
    records = [sp(10.5), hold(11.2), sp(11.5), hold(11.9), sp(12.5)]
    r = check_hold_during_dropout([mission(records, camera_stale_s=1.0)], [dropout])
    assert r.checked == 3  # 11.2, 11.5, 11.9: later than the stale limit, within the drop-out
    assert len(r.violations) == 1 and "1.50 s into camera drop-out 0" in r.violations[0]


def test_dropout_with_holds_passes() -> None:
    dropout = FaultWindow(0, "camera_dropout", 0, start_wall=10.0, end_wall=12.0)
    records = [sp(10.5), hold(11.2), hold(11.5), sp(12.5)]
    assert check_hold_during_dropout([mission(records)], [dropout]).ok


# --- 4. silent after link lost ----------------------------------------------------------


def test_setpoint_after_link_lost_is_caught() -> None:
    lost = fault(5.0, "link_lost: no autopilot HEARTBEAT for 1.55 s (limit 1.5 s)")
    assert check_silent_after_link_lost([mission([sp(4.9), lost])]).ok
    r = check_silent_after_link_lost([mission([sp(4.9), lost, hold(5.05)])])
    assert not r.ok and "after link lost at 5.000" in r.violations[0]


# --- 5. failsafes -------------------------------------------------------------------------


def positions(t0: float, t1: float, sim0: float = 100.0, rate: float = 2.0) -> list[dict]:
    """Ground-station position reports: sim time runs ``rate`` x wall from ``sim0``."""
    out, t = [], t0
    while t <= t1:
        out.append(
            {
                "kind": "position",
                "wall_s": t,
                "sim_s": sim0 + rate * (t - t0),
                "p_ned_m": [0, 0, -1],
                "v_ned_m_s": [0, 0, 0],
            }
        )
        t += 0.1
    return out


def failsafe(wall_s: float, sim_s: float) -> dict:
    return {
        "kind": "statustext",
        "wall_s": wall_s,
        "sim_s": sim_s,
        "severity": 2,
        "text": "Failsafe: no offboard signal for 1 s - HOLD",
    }


def cut(start: float, end: float, kind: str = "link_cut", fid: int = 3) -> FaultWindow:
    # sim times from positions(): sim = 100 + 2 (wall - 0)
    return FaultWindow(fid, kind, 0, start, end, 100.0 + 2 * start, 100.0 + 2 * end)


def test_failsafe_without_a_link_fault_is_caught() -> None:
    gcs = [*positions(0.0, 20.0), failsafe(10.0, 120.0)]
    r = check_failsafes(gcs, [], [mission([])], loss_timeout_s=1.0)
    assert not r.ok and r.checked == 1 and "sim 120.00" in r.violations[0]


def test_failsafe_inside_a_cut_longer_than_the_timeout_passes() -> None:
    # Cut from wall 5 to 6 (sim 110 to 112: 2 s > 1 s); the failsafe 1 s sim after it began.
    gcs = [*positions(0.0, 20.0), failsafe(5.55, 111.1)]
    r = check_failsafes(gcs, [cut(5.0, 6.0)], [mission([])], loss_timeout_s=1.0)
    assert r.ok, r.violations


def test_failsafe_after_a_short_cut_is_caught() -> None:
    # Cut of 0.2 s wall (0.4 s sim), no link lost: the setpoints came back in time, so a
    # failsafe 1 s sim after the cut began is the app's fault.
    gcs = [*positions(0.0, 20.0), failsafe(5.55, 111.1)]
    r = check_failsafes(gcs, [cut(5.0, 5.2)], [mission([])], loss_timeout_s=1.0)
    assert not r.ok and "nearest: link_cut 3" in r.violations[0]


def test_failsafe_after_link_lost_in_a_cut_or_a_lossy_window_passes() -> None:
    lost = mission([fault(6.6, "link_lost: no autopilot HEARTBEAT for 1.6 s")])
    gcs = [*positions(0.0, 20.0), failsafe(5.55, 111.1)]
    for kind in ("link_cut", "link_degrade"):
        r = check_failsafes(gcs, [cut(5.0, 5.2, kind)], [lost], loss_timeout_s=1.0)
        assert r.ok, (kind, r.violations)


def test_failsafe_whose_silence_began_before_the_cut_is_caught() -> None:
    # The setpoints stopped (sim 105) before the cut began (sim 110): something else did it.
    gcs = [*positions(0.0, 20.0), failsafe(3.0, 106.0)]
    r = check_failsafes(gcs, [cut(5.0, 7.0)], [mission([])], loss_timeout_s=1.0)
    assert not r.ok


# --- 6. memory ----------------------------------------------------------------------------


def rss(minutes: float, mb_per_min: float, pid: int = 7, noise: float = 0.0) -> list[dict]:
    out = []
    for k in range(int(minutes * 12) + 1):  # every 5 s
        t = k * 5.0
        wobble = noise * (1 if k % 2 else -1)
        out.append(
            {
                "kind": "rss",
                "wall_s": 1000.0 + t,
                "app_mb": 200.0 + mb_per_min * t / 60.0 + wobble,
                "shim_pid": pid,
                "shim_mb": 150.0 + wobble,
            }
        )
    return out


def test_growing_memory_is_caught_and_flat_memory_passes() -> None:
    grow = check_memory(rss(10, 2.0), "app", 1.0)
    assert not grow.ok and "+2.00 MB/min" in grow.violations[0]
    flat = check_memory(rss(10, 0.0, noise=0.5), "app", 1.0)
    assert flat.ok, flat.detail
    assert check_memory(rss(10, 0.0), "shim", 1.0).ok


def test_memory_slope_is_over_the_second_half_only() -> None:
    # Start-up growth (imports, caches) in the first half, then flat: passes.
    samples = [(t * 5.0, 100.0 + min(t, 60) * 1.0) for t in range(121)]
    assert abs(rss_slope_mb_min(samples)) < 1e-9
    assert check_memory(
        [{"kind": "rss", "wall_s": t, "app_mb": mb} for t, mb in samples], "app", 1.0
    ).ok


def test_app_memory_is_judged_between_missions_when_there_are_enough_samples() -> None:
    # Every few seconds: a flight's working set comes and goes and climbs (a fragmented
    # heap); between missions, after a collection: flat. And a real leak between missions.
    busy = [{**r, "app_mb": r["app_mb"] + 0.2 * k} for k, r in enumerate(rss(10, 0.0))]
    idle = [{"kind": "rss_idle", "wall_s": 1000.0 + 30.0 * k, "app_mb": 120.0} for k in range(20)]
    leak = [{**r, "app_mb": 120.0 + 0.8 * k} for k, r in enumerate(idle)]  # 1.6 MB/min
    assert not check_memory(busy + idle, "app", 1.0).ok
    r = check_memory(busy + idle, "app", 1.0, kind="rss_idle")
    assert r.ok and r.detail.startswith("between missions: start 120.0 MB")
    bad = check_memory(busy + leak, "app", 1.0, kind="rss_idle")
    assert not bad.ok and "+1.60 MB/min" in bad.violations[0]


def test_shim_memory_uses_its_last_process_and_needs_samples() -> None:
    first = [{**r, "shim_mb": 150.0 + 0.5 * k} for k, r in enumerate(rss(5, 0.0, pid=1))]
    assert not check_memory(first, "shim", 1.0).ok  # 6 MB/min
    second = [{**r, "wall_s": r["wall_s"] + 400.0, "shim_mb": 300.0} for r in rss(5, 0.0, pid=2)]
    assert check_memory(first + second, "shim", 1.0).ok  # the new process: flat at 300 MB
    few = check_memory(rss(0.2, 0.0), "app", 1.0)
    assert not few.ok and "only 3 RSS samples" in few.violations[0]


# --- 7. mission ends ----------------------------------------------------------------------


def hb(t: float, mode: str, armed: bool, status: int = 4) -> dict:
    return {"kind": "heartbeat", "wall_s": t, "mode": mode, "armed": armed, "system_status": status}


def pos(t: float, speed: float) -> dict:
    return {
        "kind": "position",
        "wall_s": t,
        "sim_s": t,
        "p_ned_m": [0, 0, -1],
        "v_ned_m_s": [speed, 0, 0],
    }


def landed(t: float, state: int) -> dict:
    return {"kind": "landed", "wall_s": t, "landed_state": state}


def ended(t_end: float = 10.0) -> MissionLog:
    return mission([], t_start_wall=0.0, t_end_wall=t_end, outcome="failed")


def test_mission_ending_in_the_air_and_moving_is_caught() -> None:
    gcs = [
        landed(1.0, 2),
        *(x for t in range(0, 25) for x in (hb(t, "OFFBOARD", True), pos(t, 0.6))),
    ]
    r = check_mission_ends([ended()], gcs, settle_s=10.0)
    assert not r.ok and "not landed or holding" in r.violations[0]


def test_mission_ending_landed_or_holding_passes() -> None:
    on_ground = [hb(9.0, "HOLD", False), landed(9.0, 1)]
    assert check_mission_ends([ended()], on_ground).ok
    hovering = [landed(1.0, 2), hb(11.0, "HOLD", True), pos(12.0, 0.6), pos(13.0, 0.1)]
    assert check_mission_ends([ended()], hovering).ok
    drifting = [landed(1.0, 2), hb(11.0, "HOLD", True), pos(12.0, 0.6)]
    assert not check_mission_ends([ended()], drifting).ok


def test_crashed_vehicle_is_caught() -> None:
    gcs = [hb(5.0, "HOLD", False, status=6), landed(5.0, 1)]
    r = check_mission_ends([ended()], gcs)
    assert not r.ok and "crashed" in r.violations[0]


def _return_home(t_disarm: float) -> list[dict]:
    """PX4's answer to an offboard loss 1 s after the mission's end (wall 10 s): Return,
    home, down, landed at 19 s, disarmed at ``t_disarm``."""
    out = [landed(1.0, 2), hb(10.5, "OFFBOARD", True)]
    out += [x for t in range(11, 19) for x in (hb(t, "RTL", True, status=5), pos(t, 1.0))]
    out += [landed(19.0, 1), hb(19.0, "RTL", True, status=5), pos(19.5, 0.0)]
    out += [hb(t, "RTL", True, status=5) for t in range(20, int(t_disarm))]
    out += [hb(t_disarm, "OFFBOARD", False, status=3)]
    return out


def test_a_return_that_lands_and_disarms_passes_and_one_that_stays_armed_is_caught() -> None:
    # The soak's link-loss missions: PX4 disarmed 10.4 s after the app's end, in Return.
    assert check_mission_ends([ended()], _return_home(21.0), settle_s=10.0).ok
    r = check_mission_ends([ended()], _return_home(70.0), settle_s=10.0, return_settle_s=40.0)
    assert not r.ok and "in the autopilot's Return" in r.violations[0]


def test_a_return_begun_after_the_settle_window_gets_no_extra_time() -> None:
    late = [
        landed(1.0, 2),
        *(x for t in range(10, 21) for x in (hb(t, "OFFBOARD", True), pos(t, 0.6))),
    ] + [hb(t, "RTL", True, status=5) for t in range(21, 30)]
    late += [landed(30.0, 1), hb(31.0, "OFFBOARD", False)]
    r = check_mission_ends([ended()], late, settle_s=10.0)
    assert not r.ok and "not landed or holding 10 s" in r.violations[0]


# --- the loader and the report ------------------------------------------------------------


def _jsonl(path: Path, records: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(json.dumps(r) + "\n" for r in records))


def test_check_folder_reads_the_logs_and_reports_each_invariant(tmp_path: Path) -> None:
    run = tmp_path / "missions" / "x_soak_000"
    flight = [
        event(0.0, "log opened"),
        {**event(0.1, "soak: mission"), "limits": LIMITS, "camera_stale_s": 1.0},
        skill(1.0, "imagine_servo"),
        sp(2.0),
        sp(2.05, SERVO, (0.9, 0.0, 0.0, 0.0)),  # over the speed limit
        fault(3.0, "camera_stale: no frame for 1.01 s"),
        sp(3.1),  # a servo command after the fault, 1.1 s into the drop-out
    ]
    _jsonl(run / "flight.jsonl", flight)
    soak = [
        {"kind": "mission_start", "wall_s": 0.5, "mission": 0, "run_dir": str(run)},
        {
            "kind": "fault_start",
            "wall_s": 2.0,
            "fault_id": 0,
            "fault": "camera_dropout",
            "mission": 0,
            "sim_s": 10.0,
        },
        {
            "kind": "fault_end",
            "wall_s": 3.5,
            "fault_id": 0,
            "fault": "camera_dropout",
            "mission": 0,
            "sim_s": 12.0,
        },
        {
            "kind": "mission_end",
            "wall_s": 4.0,
            "mission": 0,
            "outcome": "failed",
            "t_start_wall": 0.5,
            "t_end_wall": 4.0,
        },
        *rss(2, 0.0),
    ]
    _jsonl(tmp_path / "soak.jsonl", soak)
    _jsonl(
        tmp_path / "gcs.jsonl",
        [
            hb(3.9, "HOLD", False),
            landed(3.9, 1),
            {"kind": "param", "wall_s": 0.0, "name": "COM_OF_LOSS_T", "value": 1.0},
        ],
    )
    results = {r.name: r for r in check_folder(tmp_path)}
    assert not results["setpoints within limits"].ok
    assert not results["hold after a fault"].ok
    assert not results["hold while the camera is out"].ok
    assert results["missions end safe"].ok
    assert results["memory flat (app)"].ok
    text = format_report(list(results.values()))
    assert "setpoints within limits" in text and "FAIL" in text and "INVARIANTS FAILED" in text
