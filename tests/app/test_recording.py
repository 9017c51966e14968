"""The flight's Rerun recording, read back with Rerun's own reader (``rerun.chunk.RrdReader``):
the streams a run folder's log and images give, their sim-time stamps, the live recorder's
taps (every k-th camera frame, images, records) and ``i2s-flight view``'s refusals."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

rr = pytest.importorskip("rerun")

from i2s_flight.app.cli import app  # noqa: E402
from i2s_flight.app.recorder import LiveRecorder, check_view_host  # noqa: E402
from i2s_flight.app.recording import RECORDING_NAME, TIMELINE, door_boxes, file_sink, record_run  # noqa: E402
from i2s_flight.app.run_folder import RunFolder  # noqa: E402
from i2s_flight.safety import GovernorResult  # noqa: E402
from i2s_flight.types import BodyVelocityCommand, Frame, Intrinsics, Twist  # noqa: E402


def read_streams(path: Path) -> dict[str, list[float]]:
    """Entity path -> its sim-time stamps in seconds (static entities: ``[]``), with
    Rerun's reader; a file without a footer (a killed writer) reads too."""
    streams: dict[str, list[float]] = {}
    store = rr.chunk.RrdReader(path).stream().collect()
    for chunk in store.stream().to_chunks():
        times = streams.setdefault(chunk.entity_path, [])
        if TIMELINE in chunk.timeline_names:
            col = chunk.to_record_batch().column(TIMELINE)
            times += [t.total_seconds() for t in col.to_pylist()]
    return {k: sorted(v) for k, v in streams.items()}


def _scalars(path: Path, entity: str) -> list[list[float]]:
    """The values of a Scalars entity, row by row in time order."""
    rows: list[tuple[float, list[float]]] = []
    for chunk in rr.chunk.RrdReader(path).stream().collect().stream().to_chunks():
        if chunk.entity_path != entity or TIMELINE not in chunk.timeline_names:
            continue
        batch = chunk.to_record_batch()
        times = [t.total_seconds() for t in batch.column(TIMELINE).to_pylist()]
        rows += zip(times, batch.column("Scalars:scalars").to_pylist(), strict=True)
    return [v for _, v in sorted(rows, key=lambda r: r[0])]


def _image(value: int, size: int = 32) -> np.ndarray:
    img = np.zeros((size, size, 3), np.uint8)
    img[:, :, 0] = value
    img[size // 4 : size // 2, :, 1] = 200
    return img


def _fly_log(run: RunFolder, t: list[float]) -> dict[str, list[float]]:
    """A small flight's log: telemetry, setpoints, servo steps of two subgoals with their
    images, skill changes and a fault; returns the t_s written per kind."""
    written: dict[str, list[float]] = {}
    with run.open_log(clock=lambda: t[0]) as log:
        log.skill("imagine_servo", "start")
        for k in range(2):
            run.save_image("subgoals", f"{k:03d}", _image(50 + k))
            log.write(
                "subgoal", subgoal=k, difference=float("inf") if k == 0 else 900.0, source="oracle"
            )
            for i in range(10):
                t[0] += 0.1
                step = 10 * k + i
                log.telemetry(
                    _Snapshot(p_ned_m=np.array([0.1 * step, 0.0, -1.0]), yaw_rad=0.05 * step)
                )
                req = BodyVelocityCommand(np.array([0.5, 0.0, 0.1]), 0.2, source="servo")
                sent = BodyVelocityCommand(np.array([0.4, 0.0, 0.1]), 0.2, source="servo")
                log.setpoint(req, GovernorResult(sent, ("speed_xy",) if i < 5 else (), i < 5))
                log.servo(
                    step=step,
                    subgoal=k,
                    photometric_error=2000.0 - 50 * step,
                    twist=Twist(
                        np.array([0.1, 0.0, 0.3]), np.array([0.0, 0.02, 0.0]), frame="camera"
                    ),
                )
                for kind in ("telemetry", "setpoint", "servo"):
                    written.setdefault(kind, []).append(t[0])
            run.save_image("reached", f"{k:03d}", _image(150 + k))
        t[0] += 0.1
        log.fault("camera stale", reason="test")
        log.skill("imagine_servo", "ok")
    return written


class _Snapshot:
    def __init__(self, p_ned_m: np.ndarray, yaw_rad: float) -> None:
        self.p_ned_m, self.yaw_rad = p_ned_m, yaw_rad
        self.v_ned_m_s = np.zeros(3)
        self.in_air, self.stamp_s = True, 0.0


DOOR = {
    "center_ned_m": [3.0, 0.5, -1.0],
    "width_m": 0.9,
    "height_m": 2.0,
    "wall_thickness_m": 0.1,
    "normal_ned": [1.0, 0.0, 0.0],
}


def _judge(run: RunFolder) -> None:
    trajectory = [[0.2 * i, 0.1 * i, 0.0, -1.0] for i in range(12)]
    (run.path / "judge.json").write_text(
        json.dumps(
            {"outcome": "crossed", "world": {"door": DOOR}, "trajectory_true_ned": trajectory}
        )
    )


def test_a_run_folder_replays_into_every_stream_on_the_log_s_sim_time(tmp_path: Path) -> None:
    run = RunFolder(tmp_path, "rec")
    written = _fly_log(run, [10.0])
    _judge(run)
    counts = record_run(run.path, [file_sink(run.path / RECORDING_NAME)])
    streams = read_streams(run.path / RECORDING_NAME)

    # Signals per servo step, stamped with the servo records' t_s (sim time), none lost.
    for name in ("photometric_error", "speeds", "subgoal"):
        assert streams[f"/signals/{name}"] == pytest.approx(written["servo"])
    for which in ("requested", "sent"):  # the four axes as the series of one entity
        assert streams[f"/signals/setpoint/{which}"] == pytest.approx(written["setpoint"])
    assert _scalars(run.path / RECORDING_NAME, "/signals/setpoint/sent")[0] == pytest.approx(
        [0.4, 0.0, 0.1, 0.2]
    )
    assert streams["/world/vehicle"] == pytest.approx(written["telemetry"])
    # Each subgoal at its record, each reached view at the next subgoal / the skill's end.
    assert len(streams["/foresight/subgoal"]) == 2 and len(streams["/foresight/reached"]) == 2
    assert (
        streams["/foresight/subgoal"][0]
        < streams["/foresight/reached"][0]
        <= streams["/foresight/subgoal"][1]
    )
    # The governor's reasons when a new set applies: the same clip again is not repeated.
    assert len(streams["/log/governor"]) == 1
    assert streams["/log/events"]  # subgoals, skills, the fault
    # The world: the door (static) and the true path on the timeline.
    assert streams["/world/door"] == []
    assert streams["/world/trajectory/true"] == pytest.approx([0.2 * i for i in range(1, 12)])
    assert streams["/world/trajectory/estimated"]
    assert "/camera/image" not in streams  # a run folder keeps no camera frames
    assert counts["servo"] == 20 and counts["subgoal_image"] == 2 and counts["fault"] == 1
    # One timeline only: sim time (no wall-clock log_time, no log_tick).
    store = rr.chunk.RrdReader(run.path / RECORDING_NAME).stream().collect()
    assert {n for c in store.stream().to_chunks() for n in c.timeline_names} == {TIMELINE}


def test_the_live_recorder_taps_the_log_the_images_and_every_kth_frame(tmp_path: Path) -> None:
    run = RunFolder(tmp_path, "live")
    t = [0.0]
    recorder = LiveRecorder(run.path, camera_every=3)
    log = run.open_log(clock=lambda: t[0])
    recorder.attach(log, run)
    intr = Intrinsics(fx=30.0, fy=30.0, cx=16.0, cy=16.0, width=32, height=32)
    frame_times = []
    for i in range(10):
        t[0] = 1.0 + 0.05 * i
        recorder.on_frame(Frame(rgb=_image(10 * i), stamp_s=t[0], intrinsics=intr, index=i))
        frame_times.append(t[0])
        log.servo(
            step=i, subgoal=0, photometric_error=100.0 + i, twist=Twist(np.zeros(3), np.zeros(3))
        )
    run.save_image("subgoals", "000", _image(7))
    run.save_image("other", "x", _image(9))  # not a subgoal or a reached view: not recorded
    log.close()
    report = recorder.close()
    streams = read_streams(run.path / RECORDING_NAME)
    assert streams["/camera/image"] == pytest.approx(frame_times[::3])  # frames 0, 3, 6, 9
    assert streams["/signals/photometric_error"] == pytest.approx(frame_times)
    assert streams["/foresight/subgoal"] == pytest.approx([frame_times[-1]])
    assert report["dropped"] == 0 and report["failed"] is None
    assert report["counts"]["camera"] == 4


def test_a_full_queue_drops_instead_of_waiting(tmp_path: Path) -> None:
    recorder = LiveRecorder(tmp_path, queue_size=1)
    record: dict[str, Any] = {"t_s": 0.0, "kind": "event", "message": "x"}
    for _ in range(2000):  # far faster than the worker converts them
        recorder.on_record(record)
    recorder.close()
    assert recorder.dropped > 0


def test_door_boxes_leave_the_opening_free() -> None:
    centers, half, yaw = door_boxes(DOOR)
    assert yaw == pytest.approx(0.0)
    c = np.array(DOOR["center_ned_m"])
    for center, h in zip(centers, half, strict=True):  # the opening's centre is in no box
        assert np.any(np.abs(c - center) > h)
    # The side boxes' inner faces are the opening's edges.
    assert centers[0][1] - half[0][1] == pytest.approx(c[1] + 0.45)
    assert centers[1][1] + half[1][1] == pytest.approx(c[1] - 0.45)


@pytest.mark.parametrize("host", ["0.0.0.0", "192.168.1.10", "::", "example.org"])
def test_the_view_is_refused_off_loopback(host: str) -> None:
    with pytest.raises(ValueError, match="--view-host"):
        check_view_host(host)
    assert check_view_host("127.0.0.1") == "127.0.0.1" and check_view_host("::1") == "::1"


def test_mission_view_off_loopback_exits_2_before_flying(tmp_path: Path) -> None:
    path = tmp_path / "m.yaml"
    path.write_text("name: v\nsteps:\n  - skill: takeoff\n    alt_m: 1.0\n  - skill: land\n")
    result = CliRunner().invoke(
        app,
        ["mission", str(path), "--view", "--view-host", "0.0.0.0", "--out", str(tmp_path / "runs")],
    )
    assert result.exit_code == 2, result.output
    assert "loopback only" in result.output and not (tmp_path / "runs").exists()


def test_view_builds_a_run_s_recording_and_names_an_eval_folder_s_episodes(tmp_path: Path) -> None:
    run = RunFolder(tmp_path / "runs", "rec")
    _fly_log(run, [0.0])
    runner = CliRunner()
    result = runner.invoke(app, ["view", str(run.path), "--no-serve"])
    assert result.exit_code == 0, result.output
    assert "built from the log" in result.output
    assert read_streams(run.path / RECORDING_NAME)["/signals/photometric_error"]
    # An evaluation folder: its episode records name their runs.
    ev = tmp_path / "eval"
    (ev / "episodes" / "oracle").mkdir(parents=True)
    (ev / "episodes" / "oracle" / "1000000.json").write_text(json.dumps({"run_dir": str(run.path)}))
    result = runner.invoke(app, ["view", str(ev), "--no-serve"])
    assert (
        result.exit_code == 2 and "--episode" in result.output and "oracle/1000000" in result.output
    )
    result = runner.invoke(app, ["view", str(ev), "--episode", "oracle/1000000", "--no-serve"])
    assert result.exit_code == 0 and "recorded in flight" in result.output  # built above
    result = runner.invoke(app, ["view", str(ev), "--episode", "oracle/7", "--no-serve"])
    assert result.exit_code == 2 and "not in" in result.output
    result = runner.invoke(app, ["view", str(tmp_path / "nowhere"), "--no-serve"])
    assert result.exit_code == 2 and "no such folder" in result.output


def test_an_arm_s_twists_and_wrist_pose_are_recorded(tmp_path: Path) -> None:
    from i2s_flight.app.recording import FlightRecording

    rec = FlightRecording([file_sink(tmp_path / RECORDING_NAME)])
    cube = {"name": "red_cube", "shape": "box", "p_m": [0.4, 0.0, 0.02], "q_wxyz": [1, 0, 0, 0]}
    world = {"objects": [{**cube, "size_m": [0.04] * 3, "rgb": [1, 0, 0]}]}
    world["T_base_cam_goal"] = [1, 0, 0, 0.4, 0, 1, 0, 0, 0, 0, 1, 0.2, 0, 0, 0, 1]
    rec.record({"t_s": 0.0, "kind": "event", "message": "connected", "world": world})
    T = np.eye(4)
    for i in range(5):
        T[:3, 3] = [0.3, 0.01 * i, 0.2]
        rec.record({"t_s": 0.1 * i, "kind": "telemetry", "T_base_cam": T.tolist()})
        twist = {"v_cam_m_s": [0.01, 0.0, 0.02], "w_cam_rad_s": [0.0, 0.0, 0.1]}
        rec.record({"t_s": 0.1 * i, "kind": "setpoint", "requested": twist, "sent": twist})
    rec.close()
    streams = read_streams(tmp_path / RECORDING_NAME)
    assert streams["/world/vehicle"] == pytest.approx([0.1 * i for i in range(5)])
    sent = _scalars(tmp_path / RECORDING_NAME, "/signals/setpoint/sent")
    assert sent[0] == pytest.approx([0.01, 0.0, 0.02, 0.0, 0.0, 0.1])  # v then w, camera frame
    assert streams["/world/scene"] == [] and streams["/world/goal_camera"] == []  # static
    assert rec.counts["scene"] == 1
