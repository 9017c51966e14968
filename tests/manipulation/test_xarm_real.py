"""The real xArm backend at its boundary, as far as a machine without an arm allows: the
twist -> SDK-argument conversion (tool frame, lever arm, mm/s and deg/s), connecting with
the real SDK to addresses where no controller answers, the SDK's codes as messages, the
cameras through the real OpenCV backend, and the SDK call sequence (a recording stand-in
for the controller: there is no other way to see the calls without hardware)."""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from i2s_flight.camera import make_camera
from i2s_flight.frames import euler_to_matrix, make_transform
from manipulation.arm import Arm, ArmError
from manipulation.poses import matrix_to_rotvec, rotvec_to_matrix
from manipulation.xarm_real import (
    SDK_CODES,
    SyncCameras,
    T_base_tool_from_sdk,
    XArmReal,
    cam_twist_to_tool,
    controller_error_text,
    describe_code,
    parse_tool_cam,
    sdk_cartesian_velocity,
)

pytest.importorskip("xarm.wrapper")

T_TOOL_CAM = make_transform(euler_to_matrix(0.2, -0.1, 1.2), np.array([0.07, -0.02, 0.10]))


def _exp(xi: np.ndarray, dt: float) -> np.ndarray:
    """The motion of a body twist held for ``dt`` (first order is enough for small dt)."""
    return make_transform(rotvec_to_matrix(xi[3:] * dt), xi[:3] * dt)


def test_a_camera_twist_becomes_the_tool_twist_that_moves_the_camera_so():
    T_base_tool = make_transform(euler_to_matrix(np.pi, 0.1, -0.4), np.array([0.3, 0.1, 0.4]))
    v_cam = np.array([0.02, -0.05, 0.03, 0.3, -0.2, 0.5])
    v_tool = cam_twist_to_tool(v_cam, T_TOOL_CAM)
    dt = 1e-4
    T_cam_moved = T_base_tool @ _exp(v_tool, dt) @ T_TOOL_CAM
    T_cam_wanted = T_base_tool @ T_TOOL_CAM @ _exp(v_cam, dt)
    np.testing.assert_allclose(T_cam_moved, T_cam_wanted, atol=1e-7)
    # The lever arm: turning the camera about its own axis sweeps the tool around it.
    T = make_transform(np.eye(3), np.array([0.07, 0.0, 0.10]))
    v = cam_twist_to_tool(np.array([0, 0, 0, 0, 0, 1.0]), T)
    np.testing.assert_allclose(v, [0.0, -0.07, 0.0, 0.0, 0.0, 1.0], atol=1e-15)


def test_sdk_units_are_mm_per_s_and_deg_per_s():
    speeds = sdk_cartesian_velocity(np.array([0.1, -0.02, 0.0015, 1.0, -0.5, np.pi]))
    np.testing.assert_allclose(speeds, [100.0, -20.0, 1.5, 57.29577951, -28.64788976, 180.0])
    with pytest.raises(ArmError, match="refusing a non-finite tool twist"):
        sdk_cartesian_velocity(np.array([0, np.nan, 0, 0, 0, 0]))


def test_sdk_pose_is_mm_and_fixed_axis_rpy():
    # xArm6's home: 207 mm ahead, 112 mm up, roll 180 deg: the tool's z points down.
    T = T_base_tool_from_sdk([207.0, 0.0, 112.0, np.pi, 0.0, 0.0])
    np.testing.assert_allclose(T[:3, 3], [0.207, 0.0, 0.112])
    np.testing.assert_allclose(T[:3, 2], [0, 0, -1], atol=1e-12)
    T = T_base_tool_from_sdk([0, 0, 0, 0.0, 0.0, np.pi / 2])  # yaw: tool x along base y
    np.testing.assert_allclose(T[:3, 0], [0, 1, 0], atol=1e-12)
    T = parse_tool_cam("0.07,0,0.1,0,0,90")
    np.testing.assert_allclose(T[:3, 3], [0.07, 0, 0.1])
    np.testing.assert_allclose(matrix_to_rotvec(T[:3, :3]), [0, 0, np.pi / 2], atol=1e-12)
    with pytest.raises(ValueError, match=r"--tool-cam: expected x,y,z,roll,pitch,yaw .* got '1,2'"):
        parse_tool_cam("1,2")


def test_every_sdk_code_has_a_message():
    from xarm.x3.code import APIState

    codes = {v for k, v in vars(APIState).items() if not k.startswith("_") and isinstance(v, int)}
    assert codes <= set(SDK_CODES), sorted(codes - set(SDK_CODES))
    assert "not connected" in describe_code(-1)
    assert "uncleared error" in describe_code(1)
    assert describe_code(4242) == "unknown SDK code 4242"
    assert "Emergency Stop" in controller_error_text(1)
    assert controller_error_text(0) == "no controller error"


def test_connecting_where_no_controller_listens_fails_fast_with_the_real_sdk():
    t0 = time.monotonic()
    with pytest.raises(
        ArmError, match=r"xarm-real 127\.0\.0\.1: cannot connect .*connect socket failed"
    ):
        XArmReal("127.0.0.1", connect_timeout_s=5.0)
    assert time.monotonic() - t0 < 5.0


@pytest.fixture
def silent_controller():
    """A TCP listener on the controller's port 502 that accepts and never answers."""
    srv = socket.socket()
    srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        srv.bind(("127.0.0.1", 502))
    except OSError as e:
        srv.close()
        pytest.skip(f"cannot listen on 127.0.0.1:502 (needs root and a free port): {e}")
    srv.listen(4)
    srv.settimeout(0.2)
    conns: list[socket.socket] = []
    stop = threading.Event()

    def accept() -> None:
        while not stop.is_set():
            with contextlib.suppress(OSError):
                conns.append(srv.accept()[0])

    t = threading.Thread(target=accept, daemon=True)
    t.start()
    yield conns
    stop.set()
    t.join(2)
    for c in conns:
        c.close()
    srv.close()


def test_a_silent_controller_fails_in_bounded_time(silent_controller):
    t0 = time.monotonic()
    with pytest.raises(ArmError, match=r"no answer within 1\.5 s"):
        XArmReal("127.0.0.1", connect_timeout_s=1.5)
    assert 1.4 < time.monotonic() - t0 < 3.0
    assert silent_controller  # the SDK did reach the listener


def test_the_cli_reports_an_unreachable_arm():
    from i2s_flight.app.cli import app

    t0 = time.monotonic()
    result = CliRunner().invoke(app, ["agent", "xarm", "--ip", "127.0.0.1"])
    assert result.exit_code == 2
    assert time.monotonic() - t0 < 10.0


def _clip(path: Path, n: int = 20, size: tuple[int, int] = (160, 120)) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter.fourcc(*"MJPG"), 30.0, size)
    for k in range(n):
        img = np.full((size[1], size[0], 3), 40, np.uint8)
        cv2.circle(img, (20 + 5 * k, 60), 15, (0, 0, 255), -1)
        writer.write(img)
    writer.release()
    return path


def test_cameras_come_through_the_opencv_backend(tmp_path):
    clip = str(_clip(tmp_path / "wrist.avi"))
    camera = make_camera("opencv", source=clip, vfov_deg=60.0, width=64, height=64, loop=True)
    cams = SyncCameras({"wrist": camera})
    try:
        frame = cams.latest("wrist")
        assert frame.rgb.shape == (64, 64, 3) and frame.intrinsics.width == 64
        assert frame.rgb[..., 0].max() > 150  # the red disc, as RGB
        with pytest.raises(ArmError, match=r"no 'overhead' camera \(have: \['wrist'\]\)"):
            cams.latest("overhead")
    finally:
        cams.close()


class RecordingSDK:
    """Stands in for ``XArmAPI`` where no controller exists: records every call and
    answers like a healthy xArm6 (code 0), unless ``fail`` names a method."""

    def __init__(self, ip: str, fail: dict[str, int] | None = None) -> None:
        self.ip, self.fail = ip, fail or {}
        self.calls: list[tuple[str, tuple[Any, ...], dict[str, Any]]] = []
        self.connected, self.axis, self.error_code = False, 6, 0

    def _call(self, name: str, *args: Any, **kw: Any) -> int:
        self.calls.append((name, args, kw))
        return self.fail.get(name, 0)

    def connect(self) -> None:
        self.connected = True

    def disconnect(self) -> None:
        self.connected = False

    def __getattr__(self, name: str) -> Any:
        return lambda *a, **k: self._call(name, *a, **k)

    def get_position(self, is_radian: bool = False) -> tuple[int, list[float]]:
        return 0, [207.0, 0.0, 112.0, np.pi, 0.0, 0.0]

    def get_servo_angle(self, is_radian: bool = False) -> tuple[int, list[float]]:
        return 0, [0.0, -0.2, -0.5, 0.0, 0.7, 0.0, 0.0]


def test_the_sdk_call_sequence_and_arguments():
    made: list[RecordingSDK] = []

    def factory(ip: str) -> RecordingSDK:
        made.append(RecordingSDK(ip))
        return made[-1]

    arm = XArmReal("10.0.0.9", T_tool_cam=T_TOOL_CAM, api_factory=factory)
    api = made[0]
    try:
        assert isinstance(arm, Arm) and arm.n_joints == 6 and api.ip == "10.0.0.9"
        names = [c[0] for c in api.calls]
        assert names == ["clean_error", "clean_warn", "motion_enable", "set_mode", "set_state"]
        assert api.calls[3][1] == (5,) and api.calls[4][1] == (0,)
        v_cam = np.array([0.02, 0.0, -0.01, 0.0, 0.1, 0.0])
        arm.apply_cam_twist(v_cam, 1.0 / 30.0)
        name, args, kw = api.calls[-1]
        assert name == "vc_set_cartesian_velocity"
        expected = sdk_cartesian_velocity(cam_twist_to_tool(v_cam, T_TOOL_CAM))
        np.testing.assert_allclose(args[0], expected)
        assert kw == {
            "is_radian": False,
            "is_tool_coord": True,
            "duration": pytest.approx(1 / 30 + 0.03),
        }
        arm.stop()
        assert api.calls[-1][1][0] == [0.0] * 6
        st = arm.state()
        np.testing.assert_allclose(
            st.T_base_cam, T_base_tool_from_sdk([207, 0, 112, np.pi, 0, 0]) @ T_TOOL_CAM
        )
        assert st.q_rad.shape == (6,)
        with pytest.raises(ArmError, match="no gripper configured"):
            arm.set_gripper(True)
    finally:
        arm.close()
    assert not api.connected and api.calls[-1][1][0] == [0.0] * 6  # close() stops first


def test_a_controller_in_error_is_reported_with_its_meaning():
    def factory(ip: str) -> RecordingSDK:
        api = RecordingSDK(ip, fail={"set_mode": 1})
        api.error_code = 2
        return api

    with pytest.raises(ArmError) as info:
        XArmReal("10.0.0.9", api_factory=factory)
    message = str(info.value)
    assert "set_mode(5) failed with code 1: the controller has an uncleared error" in message
    assert "controller error 2: The Emergency IO of the Control Box is triggered" in message
