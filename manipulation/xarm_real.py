"""A real UFACTORY xArm (5/6/7, Lite 6, 850) through ``xarm-python-sdk`` (extra ``xarm``).

Velocity control in Cartesian tool coordinates (the SDK's mode 5):

1. Connect (bounded: the SDK's own connect can take 12 s or more on a silent address),
   clear errors and warnings, ``motion_enable(True)``, ``set_mode(5)``, ``set_state(0)``.
2. Every tick: the wrist-camera twist becomes the tool's twist through the rigid mount
   ``T_tool_cam`` (the adjoint: ``w_tool = R w_cam``, ``v_tool = R v_cam + t x w_tool``),
   then SDK units, mm/s and deg/s, sent with ``vc_set_cartesian_velocity(...,
   is_tool_coord=True, duration=dt + margin_s)``: the controller stops by itself after
   ``duration`` if the agent stops talking (firmware >= 1.8.0), so after the agent's
   safety layer stops applying a command the arm moves at most ``margin_s`` longer.
3. ``stop()`` sends a zero velocity (``duration=0``: in force until the next command).

``T_tool_cam`` is relative to the controller's TCP frame (its ``set_tcp_offset``): get it
from a hand-eye calibration. The SDK reports the TCP pose as x, y, z (mm) and roll,
pitch, yaw, fixed axes: ``R = Rz(yaw) Ry(pitch) Rx(roll)``.

Cameras are :mod:`i2s_flight.camera` backends (``opencv``: a USB wrist camera, an optional
overhead one) run on a private event loop, since the Arm protocol is synchronous.
"""

from __future__ import annotations

import asyncio
import logging
import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from i2s_flight.camera import Camera, CameraError, make_camera
from i2s_flight.frames import euler_to_matrix, make_transform, velocity_twist_matrix
from i2s_flight.types import Frame
from manipulation.arm import ArmError, ArmState

log = logging.getLogger(__name__)

#: A wrist camera 7 cm along the tool's z and 5 cm off its x axis, looking along z: a
#: placeholder until the hand-eye calibration gives the real one.
DEFAULT_T_TOOL_CAM = make_transform(np.eye(3), np.array([0.05, 0.0, 0.07]))

# The SDK's API return codes (xarm.x3.code.APIState), as messages.
SDK_CODES: dict[int, str] = {
    0: "ok",
    -1: "not connected to the controller",
    -2: "not ready: motion not enabled or state not set (motion_enable, set_state(0))",
    -3: "API exception (a bad parameter?)",
    -4: "command does not exist on this controller",
    -6: "Cartesian (TCP) limit",
    -7: "joint limit",
    -8: "out of range",
    -9: "emergency stop",
    -10: "no servo with this id",
    -11: "Blockly conversion failed",
    -12: "Blockly app raised an exception",
    1: "the controller has an uncleared error",
    2: "the controller has an uncleared warning",
    3: "reply timeout",
    4: "TCP reply length error",
    5: "TCP sequence number error",
    6: "TCP protocol flag error",
    7: "TCP reply does not match the command",
    8: "write to the controller failed (link down?)",
    9: "state not ready",
    10: "result invalid",
    11: "other error",
    12: "parameter error",
    20: "host id error (end-effector IO or linear track)",
    21: "Modbus baud rate not supported",
    22: "end-effector Modbus baud rate incorrect",
    23: "Modbus reply length error",
    31: "trajectory read/write failed",
    32: "trajectory read/write timed out",
    33: "trajectory playback timed out",
    34: "trajectory playback failed",
    41: "suction cup timed out",
    51: "wrong mode for this command (velocity control needs set_mode(5))",
    80: "linear track fault",
    81: "linear track SCI is low",
    82: "linear track not initialised",
    100: "wait for completion timed out",
    101: "state checks failed too often while waiting",
    102: "end effector (gripper) fault",
    103: "end effector (gripper) not enabled",
}


def describe_code(code: int) -> str:
    """An SDK return code as words."""
    return SDK_CODES.get(int(code), f"unknown SDK code {code}")


def controller_error_text(code: int) -> str:
    """A controller error code (``api.error_code``) as the SDK's English title."""
    if code == 0:
        return "no controller error"
    try:
        from xarm.core.config.x_code import ControllerError
    except ImportError:
        return f"controller error {code}"
    info = ControllerError(code).info["en"]
    desc = f": {info['desc']}" if info.get("desc") else ""
    return f"controller error {code}: {info['title']}{desc}"


# ---------------------------------------------------------------------------- conversions


def cam_twist_to_tool(v_cam: np.ndarray, T_tool_cam: np.ndarray) -> np.ndarray:
    """The tool's twist (at the TCP, tool axes; m/s, rad/s) of a wrist-camera twist."""
    return velocity_twist_matrix(T_tool_cam) @ np.asarray(v_cam, dtype=np.float64).reshape(6)


def sdk_cartesian_velocity(v_tool: np.ndarray) -> list[float]:
    """``[vx vy vz (m/s), wx wy wz (rad/s)]`` -> the SDK's ``[mm/s x3, deg/s x3]``."""
    v = np.asarray(v_tool, dtype=np.float64).reshape(6)
    if not np.all(np.isfinite(v)):
        raise ArmError(f"xarm-real: refusing a non-finite tool twist {v.tolist()}")
    return [float(x) for x in (*(v[:3] * 1000.0), *np.degrees(v[3:]))]


def T_base_tool_from_sdk(position: list[float]) -> np.ndarray:
    """``get_position(is_radian=True)``: [x, y, z (mm), roll, pitch, yaw (rad)] -> 4x4 (m)."""
    x, y, z, roll, pitch, yaw = (float(v) for v in position[:6])
    return make_transform(euler_to_matrix(roll, pitch, yaw), np.array([x, y, z]) / 1000.0)


# ---------------------------------------------------------------------------- cameras


class SyncCameras:
    """Asyncio cameras (:mod:`i2s_flight.camera`) behind a synchronous ``latest(name)``:
    they run on a private event loop in a daemon thread."""

    def __init__(self, cameras: dict[str, Camera], open_timeout_s: float = 10.0) -> None:
        self._cameras = cameras
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="xarm-cameras")
        self._thread.daemon = True
        self._thread.start()
        try:
            for cam in cameras.values():
                self._call(cam.start(), open_timeout_s)
        except BaseException:
            self.close()
            raise

    def _call(self, coro: Any, timeout_s: float) -> Any:
        return asyncio.run_coroutine_threadsafe(coro, self._loop).result(timeout_s)

    def latest(self, name: str, max_age_s: float = 0.5) -> Frame:
        cam = self._cameras.get(name)
        if cam is None:
            raise ArmError(f"xarm-real: no {name!r} camera (have: {sorted(self._cameras)})")
        try:
            return self._call(cam.latest(timeout_s=max_age_s, max_age_s=max_age_s), 2 * max_age_s)
        except (CameraError, TimeoutError) as e:
            raise ArmError(f"xarm-real: camera {name!r}: {e}") from None

    def close(self) -> None:
        for cam in self._cameras.values():
            try:
                self._call(cam.close(), 5.0)
            except Exception:  # a stuck device must not keep the arm from closing
                log.exception("closing camera %r failed", cam.name)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(5.0)


# ---------------------------------------------------------------------------- the arm


def _sdk_api(ip: str) -> Any:
    from xarm.wrapper import XArmAPI

    return XArmAPI(ip, is_radian=False, do_not_open=True)


class XArmReal:
    """An xArm controller at ``ip`` (the :class:`~manipulation.arm.Arm` protocol).

    ``cameras``: camera name -> :func:`i2s_flight.camera.make_camera` options, e.g.
    ``{"wrist": {"name": "opencv", "source": 0, "vfov_deg": 60, "width": 128, "height": 128}}``.
    ``gripper``: drive the xArm Gripper (positions ``gripper_open``/``gripper_closed``).
    ``margin_s``: one velocity command stays in force on the controller for ``dt_s +
    margin_s`` (a late next command does not make the arm stutter; a silent agent stops it).
    """

    name = "xarm-real"

    def __init__(
        self,
        ip: str,
        *,
        T_tool_cam: np.ndarray | None = None,
        cameras: dict[str, dict[str, Any]] | None = None,
        gripper: bool = False,
        gripper_open: float = 850.0,
        gripper_closed: float = 0.0,
        margin_s: float = 0.03,
        connect_timeout_s: float = 10.0,
        api_factory: Callable[[str], Any] = _sdk_api,
    ) -> None:
        self.ip = ip
        self.T_tool_cam = np.asarray(
            DEFAULT_T_TOOL_CAM if T_tool_cam is None else T_tool_cam, dtype=np.float64
        )
        self._gripper = gripper
        self._gripper_pos = {False: gripper_open, True: gripper_closed}
        self._gripper_closed = False
        if not 0.0 <= margin_s <= 0.2:
            raise ValueError(f"XArmReal.margin_s: expected 0..0.2 s, got {margin_s}")
        self.margin_s = margin_s
        self.api = self._connect(api_factory, connect_timeout_s)
        self.n_joints = int(getattr(self.api, "axis", 6) or 6)
        self._q_prev: tuple[float, np.ndarray] | None = None
        try:
            self._enable()
            self._cameras = SyncCameras(
                {k: make_camera(**dict(v)) for k, v in (cameras or {}).items()}
            )
        except BaseException:
            self._disconnect()
            raise

    # --- setup ---------------------------------------------------------------------------
    def _connect(self, api_factory: Callable[[str], Any], timeout_s: float) -> Any:
        """The SDK's connect in a thread, so an address that never answers fails in
        ``timeout_s`` with an ArmError instead of hanging the agent."""
        outcome: dict[str, Any] = {}

        def connect() -> None:
            try:
                api = api_factory(self.ip)
                outcome["api"] = api
                api.connect()
                if not api.connected:
                    raise ConnectionError("the SDK says not connected")
            except Exception as e:  # the SDK raises bare Exception
                outcome["error"] = e

        worker = threading.Thread(target=connect, name=f"xarm-connect-{self.ip}", daemon=True)
        t0 = time.monotonic()
        worker.start()
        worker.join(timeout_s)
        if worker.is_alive():
            api = outcome.get("api")
            if api is not None:  # let the SDK give up in the background
                threading.Thread(target=api.disconnect, daemon=True).start()
            raise ArmError(
                f"xarm-real {self.ip}: no answer within {timeout_s:.1f} s "
                "(is the controller on, and is this its address?)"
            )
        if "error" in outcome:
            e = outcome["error"]
            raise ArmError(
                f"xarm-real {self.ip}: cannot connect after {time.monotonic() - t0:.2f} s: "
                f"{type(e).__name__}: {e} (is the controller on, and is this its address?)"
            ) from None
        return outcome["api"]

    def _check(self, what: str, code: Any) -> None:
        code = code[0] if isinstance(code, (tuple, list)) else code
        if code in (0, None):
            return
        detail = describe_code(int(code))
        if code == 1:
            detail += f" ({controller_error_text(int(getattr(self.api, 'error_code', 0)))})"
        raise ArmError(f"xarm-real {self.ip}: {what} failed with code {code}: {detail}")

    def _enable(self) -> None:
        api = self.api
        if getattr(api, "error_code", 0):
            log.warning("xarm-real %s: clearing %s", self.ip, controller_error_text(api.error_code))
        self._check("clean_error", api.clean_error())
        self._check("clean_warn", api.clean_warn())
        self._check("motion_enable", api.motion_enable(enable=True))
        self._check("set_mode(5)", api.set_mode(5))  # Cartesian velocity
        self._check("set_state(0)", api.set_state(0))
        if self._gripper:
            self._check("set_gripper_enable", api.set_gripper_enable(True))
            self._check("set_gripper_mode", api.set_gripper_mode(0))

    # --- the Arm protocol ----------------------------------------------------------------
    def state(self) -> ArmState:
        code, pos = self.api.get_position(is_radian=True)
        self._check("get_position", code)
        code, angles = self.api.get_servo_angle(is_radian=True)
        self._check("get_servo_angle", code)
        now = time.monotonic()
        q = np.asarray(angles[: self.n_joints], dtype=np.float64)
        dq = np.zeros_like(q)
        if self._q_prev is not None and now > self._q_prev[0]:  # the SDK has no cheap dq
            dq = (q - self._q_prev[1]) / (now - self._q_prev[0])
        self._q_prev = (now, q)
        T_base_tool = T_base_tool_from_sdk(pos)
        return ArmState(
            t_s=now,
            q_rad=q,
            dq_rad_s=dq,
            T_base_tool=T_base_tool,
            T_base_cam=T_base_tool @ self.T_tool_cam,
            gripper_closed=self._gripper_closed,
            extra={"error_code": float(getattr(self.api, "error_code", 0) or 0)},
        )

    def apply_cam_twist(self, v_cam: np.ndarray, dt_s: float) -> None:
        speeds = sdk_cartesian_velocity(cam_twist_to_tool(v_cam, self.T_tool_cam))
        code = self.api.vc_set_cartesian_velocity(
            speeds, is_radian=False, is_tool_coord=True, duration=float(dt_s) + self.margin_s
        )
        self._check("vc_set_cartesian_velocity", code)

    def stop(self) -> None:
        code = self.api.vc_set_cartesian_velocity(
            [0.0] * 6, is_radian=False, is_tool_coord=True, duration=0.0
        )
        self._check("stop (zero velocity)", code)

    def set_gripper(self, closed: bool) -> None:
        if not self._gripper:
            raise ArmError(f"xarm-real {self.ip}: no gripper configured (gripper=True)")
        self._check(
            "set_gripper_position",
            self.api.set_gripper_position(self._gripper_pos[bool(closed)], wait=False),
        )
        self._gripper_closed = bool(closed)

    def render(self, camera: str) -> Frame:
        return self._cameras.latest(camera)

    def close(self) -> None:
        try:
            self.stop()
        except ArmError as e:
            log.warning("%s", e)
        self._cameras.close()
        self._disconnect()

    def _disconnect(self) -> None:
        try:
            self.api.disconnect()
        except Exception:  # already gone
            log.debug("xarm-real %s: disconnect failed", self.ip, exc_info=True)


def parse_tool_cam(text: str) -> np.ndarray:
    """``"x,y,z,roll,pitch,yaw"`` (m, deg; fixed axes as the SDK) -> ``T_tool_cam``."""
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        vals = []
    if len(vals) != 6 or not all(math.isfinite(v) for v in vals):
        raise ValueError(f"--tool-cam: expected x,y,z,roll,pitch,yaw (m, deg), got {text!r}")
    R = euler_to_matrix(*np.radians(vals[3:]))
    return make_transform(R, np.array(vals[:3]))
