"""Flight log and run folder: a killed writer keeps its log; plots and images come out."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from datetime import datetime
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from i2s_flight.app.flightlog import FLUSH_INTERVAL_S, FlightLog, read_log
from i2s_flight.app.run_folder import RunFolder
from i2s_flight.app.run_plots import plot_run
from i2s_flight.safety import SafetyLimits, VehicleSnapshot, govern
from i2s_flight.types import BodyVelocityCommand, Twist

KILL_SLACK_S = 0.3

WRITER = textwrap.dedent(
    """\
    import json, os, signal, sys, time
    from i2s_flight.app.flightlog import FLUSH_INTERVAL_S, FlightLog

    log = FlightLog(sys.argv[1], clock=time.monotonic, fsync_every=0)  # flushing alone
    for i in range(300):
        log.event("tick", i=i)
    written = []  # (i, when write() returned) of each telemetry record
    if sys.argv[2] == "idle":
        time.sleep(FLUSH_INTERVAL_S + 0.3)  # nothing more is written: all 300 must survive
    else:
        pause = {"busy": 0.0, "fast": 0.001}[sys.argv[2]]  # fast: 1 kHz, 20x the setpoints
        end = time.monotonic() + 1.0
        while time.monotonic() < end:
            log.write("telemetry", i=len(written), pad="x" * 2000)
            written.append(time.monotonic())
            if pause:
                time.sleep(pause)
    print(json.dumps({"t_kill": time.monotonic(), "written": written}), flush=True)
    os.kill(os.getpid(), signal.SIGKILL)
    """
)


def _run_and_kill(path: Path, mode: str) -> dict[str, Any]:
    """The writer's own account: when it killed itself and when each write returned."""
    proc = subprocess.run(
        [sys.executable, "-c", WRITER, str(path), mode],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    account: dict[str, Any] = json.loads(proc.stdout)
    return account


@pytest.mark.parametrize("mode", ["idle", "fast", "busy"])
def test_a_killed_writer_loses_at_most_its_last_flush_interval(tmp_path: Path, mode: str) -> None:
    path = tmp_path / "flight.jsonl"
    account = _run_and_kill(path, mode)
    records = read_log(path)
    assert records[0]["kind"] == "event" and records[0]["message"] == "log opened"
    ticks = [r["i"] for r in records if r.get("message") == "tick"]
    assert ticks == list(range(300))
    tel = [r["i"] for r in records if r["kind"] == "telemetry"]
    assert tel == list(range(len(tel)))  # in order: no gap, no duplicate
    assert all(isinstance(r["t_s"], float) for r in records)
    written, t_kill = account["written"], account["t_kill"]
    assert (len(written) > 0) == (mode != "idle")
    if len(tel) < len(written):  # what was lost was written in the last interval
        lost_s = t_kill - written[len(tel)]
        # The thread flushes when caught up and at least every FLUSH_INTERVAL_S; the rest
        # is how long a loaded 2-core machine keeps it off the CPU.
        assert lost_s <= FLUSH_INTERVAL_S + KILL_SLACK_S, (
            f"{len(written) - len(tel)} of {len(written)} records lost: "
            f"the oldest was written {lost_s:.3f} s before the kill"
        )


def test_write_never_waits_for_the_disk_and_close_writes_everything(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import i2s_flight.app.flightlog as flightlog

    real_fsync = os.fsync

    def slow_fsync(fd: int) -> None:  # a disk that takes 0.2 s per fsync
        time.sleep(0.2)
        real_fsync(fd)

    monkeypatch.setattr(flightlog.os, "fsync", slow_fsync)
    path = tmp_path / "f.jsonl"
    log = FlightLog(path, clock=time.monotonic, fsync_every=1)  # fsync every line
    t0 = time.perf_counter()
    for i in range(5000):
        log.event("tick", i=i)
    log.fault("a fault is fsync'd at once, but not by the caller")
    took_s = time.perf_counter() - t0
    assert took_s < 1.0, f"5,001 writes took {took_s:.2f} s: write() waited for the disk"
    log.close()  # drains the queue: every record, in order
    records = read_log(path)
    assert [r["i"] for r in records if r.get("message") == "tick"] == list(range(5000))
    assert records[-1]["kind"] == "fault" and log.closed
    with pytest.raises(ValueError, match="write after close"):
        log.event("late")


def test_truncated_last_line_is_dropped_but_a_bad_middle_line_raises(tmp_path: Path) -> None:
    path = tmp_path / "log.jsonl"
    with FlightLog(path) as log:
        log.event("a")
        log.event("b")
    with open(path, "ab") as f:
        f.write(b'{"t_s": 1.0, "kind": "event", "mess')  # the writer died here
    assert [r["message"] for r in read_log(path)] == ["log opened", "a", "b"]
    # Something after the broken line: it is no longer a truncated tail but corruption.
    with open(path, "ab") as f:
        f.write(b'\n{"t_s": 2.0, "kind": "event", "message": "c"}\n')
    with pytest.raises(ValueError, match=r"log.jsonl:4: not a JSON object line"):
        read_log(path)
    # A UTF-8 sequence cut by the kill.
    path2 = tmp_path / "log2.jsonl"
    path2.write_bytes(b'{"t_s": 0.0, "kind": "event", "message": "ok"}\n{"message": "\xc3')
    assert read_log(path2) == [{"t_s": 0.0, "kind": "event", "message": "ok"}]


def test_records_and_helpers(tmp_path: Path) -> None:
    t = [10.0]
    with FlightLog(tmp_path / "f.jsonl", clock=lambda: t[0], fsync_every=1) as log:
        cmd = BodyVelocityCommand(np.array([3.0, 0.0, 0.0]), math.nan, source="rtvs")
        veh = VehicleSnapshot(np.array([1.0, 2.0, -1.5]), 0.1, np.zeros(3), True)
        res = govern(cmd, None, 0.05, veh, SafetyLimits())
        t[0] = 10.5
        log.setpoint(cmd, res)
        log.telemetry(veh, t_s=11.0)
        log.servo(
            step=3,
            subgoal=1,
            photometric_error=812.5,
            twist=Twist(np.array([0.3, 0.0, 0.4]), np.array([0.0, 0.1, 0.0])),
            horizon=6,
        )
        log.skill("forward", "start", index=3)
        try:
            raise RuntimeError("boom")
        except RuntimeError as e:
            log.fault("servo crashed", exc=e)
        with pytest.raises(ValueError, match="kind must be one of"):
            log.write("nonsense")
        with pytest.raises(ValueError, match="reserved"):
            log.write("event", kind="x")
    with pytest.raises(ValueError, match="write after close"):
        log.event("late")

    recs = read_log(tmp_path / "f.jsonl")
    assert [r["kind"] for r in recs] == [
        "event",
        "setpoint",
        "telemetry",
        "servo",
        "skill",
        "fault",
    ]
    sp = recs[1]
    assert sp["t_s"] == 10.5
    assert sp["requested"] == {"v_level_frd_m_s": [3.0, 0.0, 0.0], "yaw_rate_rad_s": "nan"}
    assert sp["sent"] == {"v_level_frd_m_s": [0.0, 0.0, 0.0], "yaw_rate_rad_s": 0.0}
    assert sp["reasons"] == ["nan"] and sp["clipped"] is True and sp["source"] == "rtvs"
    assert recs[2]["t_s"] == 11.0 and recs[2]["p_ned_m"] == [1.0, 2.0, -1.5]
    assert recs[2]["in_air"] is True
    sv = recs[3]
    assert sv["speed_m_s"] == pytest.approx(0.5) and sv["rot_speed_rad_s"] == pytest.approx(0.1)
    assert sv["frame"] == "camera" and sv["horizon"] == 6
    assert "RuntimeError: boom" in recs[5]["error"] and "Traceback" in recs[5]["traceback"]
    assert read_log(tmp_path / "f.jsonl", kinds=["servo", "skill"]) == recs[3:5]
    # Strict JSON on disk: no NaN literal.
    for raw in (tmp_path / "f.jsonl").read_text().splitlines():
        json.loads(raw, parse_constant=lambda c: pytest.fail(f"non-standard constant {c}"))


def test_context_manager_logs_the_exception_that_ends_the_run(tmp_path: Path) -> None:
    with pytest.raises(KeyError), FlightLog(tmp_path / "f.jsonl") as log:
        raise KeyError("gone")
    assert log.closed
    last = read_log(tmp_path / "f.jsonl")[-1]
    assert last["kind"] == "fault" and "KeyError" in last["error"]


def test_run_folder_layout_images_summary(tmp_path: Path) -> None:
    now = datetime(2025, 1, 2, 3, 4, 5)
    a = RunFolder(tmp_path / "runs", "door cross/../x", now=now)
    b = RunFolder(tmp_path / "runs", "door cross/../x", now=now)
    assert a.path.name == "20250102-030405_door-cross-..-x"
    assert b.path.name == a.path.name + "_2"
    assert a.path.parent == tmp_path / "runs"

    rgb = np.zeros((8, 10, 3), np.uint8)
    rgb[..., 0] = 255  # red
    rel = a.save_image("subgoals", "000001", rgb)
    assert rel == Path("images/subgoals/000001.png")
    back = cv2.imread(str(a.path / rel))
    assert back is not None
    assert back.shape == (8, 10, 3) and tuple(back[0, 0]) == (0, 0, 255)  # BGR on disk
    depth = np.full((4, 4), 1234, np.uint16)
    rel_d = a.save_image("depth", "d0", depth)
    back_d = cv2.imread(str(a.path / rel_d), cv2.IMREAD_UNCHANGED)
    assert back_d is not None and back_d[0, 0] == 1234
    with pytest.raises(ValueError, match="subfolder must be relative"):
        a.save_image("../out", "x", rgb)
    with pytest.raises(ValueError, match="expected HxWx3 uint8"):
        a.save_image("f", "x", np.zeros((4, 4, 3), np.float32))

    a.write_summary({"crossed": True, "pe_final": np.float64(212.0), "reasons": ("slew",)})
    assert a.read_summary() == {"crossed": True, "pe_final": 212.0, "reasons": ["slew"]}
    assert not list(a.path.glob("*.tmp"))
    log = a.open_log()
    log.close()
    assert a.log_path.is_file()
    assert RunFolder.existing(a.path).name == "door-cross-..-x"


def test_plot_run_writes_pngs(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    run = RunFolder(tmp_path, "plot")
    with run.open_log(clock=lambda: 0.0) as log:
        step = 0
        for sub in range(3):
            for k in range(15):
                pe = 4000.0 * math.exp(-0.3 * k) + 50
                tw = Twist(np.array([0.2 * math.exp(-0.2 * k), 0, 0.1]), np.array([0, 0.05, 0]))
                log.servo(step=step, subgoal=sub, photometric_error=pe, twist=tw)
                cmd = BodyVelocityCommand(np.array([1.5 if k % 5 == 0 else 0.3, 0, 0]), 0.0)
                veh = VehicleSnapshot(np.array([0.0, 0.0, -1.0]), 0.0, np.zeros(3), True)
                log.setpoint(cmd, govern(cmd, None, 0.1, veh, SafetyLimits()), t_s=step * 0.1)
                step += 1
    paths = plot_run(run.path)
    assert {p.name for p in paths} == {"photometric_error.png", "velocity.png", "setpoints.png"}
    for p in paths:
        img = cv2.imread(str(p))
        assert img is not None and img.shape[0] > 100 and img.shape[1] > 100
        assert img.std() > 5  # not a blank canvas
    # With the controller's per-step figures and the subgoals' eps_phi: the diagnostics too.
    diag = RunFolder(tmp_path, "diag")
    with diag.open_log(clock=lambda: 0.0) as log:
        log.write("subgoal", subgoal=0, eps_phi=650.0)
        for k in range(20):
            info = {
                "loss_best": 0.5,
                "loss_lsq": 0.4,
                "flow_goal_rms_px": 8.0 - 0.3 * k,
                "depth_median": 3.0,
                "horizon": 6.0,
                "pe_raw": 3000.0 - 50 * k,
            }
            tw = Twist(np.array([0.1, 0, 0]), np.zeros(3))
            log.servo(step=k, subgoal=0, photometric_error=2500.0 - 50 * k, twist=tw, info=info)
    names = {p.name for p in plot_run(diag.path)}
    assert {"photometric_error.png", "servo_diagnostics.png"} <= names
    # A log with nothing to plot yields no files and no error.
    empty = RunFolder(tmp_path, "empty")
    empty.open_log().close()
    assert plot_run(empty) == []


def test_plot_run_draws_an_arms_camera_twist_setpoints(tmp_path: Path) -> None:
    """Issue 18, case 4: an arm's setpoints (camera twist) are plotted, not empty drone axes."""
    pytest.importorskip("matplotlib")
    from i2s_flight.app.run_plots import _setpoint_axes

    run = RunFolder(tmp_path, "arm")
    with run.open_log(clock=lambda: 0.0) as log:
        for k in range(30):
            tw = {"v_cam_m_s": [0.01 * k, 0.0, 0.02], "w_cam_rad_s": [0.0, 0.1, 0.0]}
            log.write("setpoint", t_s=0.05 * k, requested=tw, sent=tw, reasons=[], clipped=False)
    records = read_log(run.log_path)
    labels, comps = _setpoint_axes([r for r in records if r["kind"] == "setpoint"])
    assert labels[0] == "v_cam x (m/s)" and len(labels) == 6
    assert comps[0](records[-1]["sent"]) == pytest.approx(0.29)
    assert comps[4](records[-1]["sent"]) == pytest.approx(0.1)
    paths = plot_run(run.path)
    assert [p.name for p in paths] == ["setpoints.png"]
    img = cv2.imread(str(paths[0]))
    assert img is not None and img.std() > 5


def test_a_log_from_before_the_rename_reads_with_the_new_velocity_key(tmp_path: Path) -> None:
    """Setpoints were logged as ``v_body_frd_m_s`` until the level frame got its name."""
    path = tmp_path / "flight.jsonl"
    old = {"kind": "setpoint", "t_s": 1.0, "requested": {"v_body_frd_m_s": [1.0, 0.0, 0.0]}}
    path.write_text(json.dumps(old) + "\n")
    (rec,) = read_log(path)
    assert rec["requested"] == {"v_level_frd_m_s": [1.0, 0.0, 0.0]}
