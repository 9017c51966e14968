"""Frame algebra: rotations, the camera mount ``T_body_cam`` and frame conversions.

Conventions (see ``types.py``): quaternions are (w, x, y, z) and ``q_a_b``/``R_a_b``
rotate vectors from frame b into frame a. ``T_a_b`` is a 4x4 homogeneous transform
with the same reading.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from i2s_flight.types import Intrinsics

# ENU (the simulator's world) <-> NED (MAVLink local frame); a proper rotation.
R_NED_ENU = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
R_ENU_NED = R_NED_ENU.T
# Body FRD <-> body FLU (URDF/PyBullet body axes).
R_FLU_FRD = np.diag([1.0, -1.0, -1.0])
# Camera optical frame (x right, y down, z forward) in body FRD for a level, forward camera.
R_FRD_CAM_LEVEL = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])


def quat_to_matrix(q_wxyz: np.ndarray) -> np.ndarray:
    w, x, y, z = np.asarray(q_wxyz, dtype=np.float64) / np.linalg.norm(q_wxyz)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (w, x, y, z) with w >= 0 (Shepperd's method)."""
    R = np.asarray(R, dtype=np.float64)
    tr = np.trace(R)
    if tr > 0:
        s = 2.0 * np.sqrt(tr + 1.0)
        q = np.array(
            [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
        )
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q = np.array(
            [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
        )
    elif R[1, 1] > R[2, 2]:
        s = 2.0 * np.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2])
        q = np.array(
            [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
        )
    else:
        s = 2.0 * np.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1])
        q = np.array(
            [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
        )
    q = q / np.linalg.norm(q)
    return q if q[0] >= 0 else -q


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def euler_to_matrix(roll_rad: float, pitch_rad: float, yaw_rad: float) -> np.ndarray:
    """Aerospace Z-Y-X: R = Rz(yaw) Ry(pitch) Rx(roll), body -> world."""
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def matrix_to_euler(R: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`euler_to_matrix`: (roll, pitch, yaw) in radians."""
    pitch = float(np.arcsin(np.clip(-R[2, 0], -1.0, 1.0)))
    roll = float(np.arctan2(R[2, 1], R[2, 2]))
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    return roll, pitch, yaw


def wrap_angle(a_rad: float) -> float:
    """An angle in [-pi, pi)."""
    return (a_rad + math.pi) % (2.0 * math.pi) - math.pi


def skew(v: np.ndarray) -> np.ndarray:
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


# ---------------------------------------------------------------------------- rotation vectors,
# yaw, interpolation: the one set of these helpers (the simulators, the arm's poses and the
# servo's synthetic scenes import them from here).


def yaw_matrix(yaw_rad: float) -> np.ndarray:
    """Rotation by ``yaw_rad`` about z."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Rodrigues: rotation by ``|rotvec|`` radians about ``rotvec``."""
    r = np.asarray(rotvec, dtype=np.float64).reshape(3)
    theta = float(np.linalg.norm(r))
    if theta < 1e-12:
        return np.eye(3)
    k = r / theta
    K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(theta) * K + (1.0 - math.cos(theta)) * (K @ K)


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Axis-angle vector of a rotation (angle in [0, pi])."""
    q = matrix_to_quat(np.asarray(R, dtype=np.float64))  # w >= 0: angle <= pi
    s = float(np.linalg.norm(q[1:]))
    if s < 1e-12:
        return np.zeros(3)
    angle = 2.0 * math.atan2(s, float(q[0]))
    return q[1:] / s * angle


def se3_exp(xi: np.ndarray) -> np.ndarray:
    """``exp`` of the twist ``xi = (v, w)`` (6,): the motion after holding it for unit time."""
    xi = np.asarray(xi, dtype=np.float64).reshape(6)
    v, w = xi[:3], xi[3:]
    th = float(np.linalg.norm(w))
    K = skew(w)
    if th < 1e-9:
        V = np.eye(3) + 0.5 * K + K @ K / 6.0
    else:
        V = np.eye(3) + (1.0 - np.cos(th)) / th**2 * K + (th - np.sin(th)) / th**3 * (K @ K)
    return make_transform(rotvec_to_matrix(w), V @ v)


def rotation_angle_deg(R: np.ndarray) -> float:
    """The angle of a rotation matrix, in degrees (0..180)."""
    c = (np.trace(R) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def slerp(q0_wxyz: np.ndarray, q1_wxyz: np.ndarray, fraction: float) -> np.ndarray:
    """Spherical interpolation along the shorter arc, unit (w, x, y, z)."""
    a = np.asarray(q0_wxyz, dtype=np.float64) / np.linalg.norm(q0_wxyz)
    b = np.asarray(q1_wxyz, dtype=np.float64) / np.linalg.norm(q1_wxyz)
    dot = float(a @ b)
    if dot < 0.0:
        b, dot = -b, -dot
    if dot > 0.9995:  # nearly equal: lerp is exact enough and stable
        q = a + fraction * (b - a)
        return q / np.linalg.norm(q)
    theta = math.acos(min(dot, 1.0))
    q = (math.sin((1.0 - fraction) * theta) * a + math.sin(fraction * theta) * b) / math.sin(theta)
    return q / np.linalg.norm(q)


def quat_distance(q_wxyz: np.ndarray, q_ref_wxyz: np.ndarray) -> float:
    """The paper's rotation error: ``min(|q - q*|, |q + q*|)`` of unit quaternions
    (about half the rotation angle in radians for small angles)."""
    a = np.asarray(q_wxyz, dtype=np.float64) / np.linalg.norm(q_wxyz)
    b = np.asarray(q_ref_wxyz, dtype=np.float64) / np.linalg.norm(q_ref_wxyz)
    return float(min(np.linalg.norm(a - b), np.linalg.norm(a + b)))


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=np.float64).reshape(3)
    return T


def invert_transform(T: np.ndarray) -> np.ndarray:
    R, t = T[:3, :3], T[:3, 3]
    return make_transform(R.T, -R.T @ t)


@dataclass(frozen=True)
class CameraMount:
    """Where the camera sits on the body: offset in body FRD and pitch up from level."""

    pitch_up_deg: float = 0.0
    offset_frd_m: tuple[float, float, float] = (0.1, 0.0, 0.0)

    @property
    def T_body_cam(self) -> np.ndarray:
        # Pitching the camera up is a negative rotation about body y (FRD: y right).
        p = np.radians(self.pitch_up_deg)
        R_tilt = np.array(
            [[np.cos(p), 0.0, np.sin(p)], [0.0, 1.0, 0.0], [-np.sin(p), 0.0, np.cos(p)]]
        )
        return make_transform(R_tilt @ R_FRD_CAM_LEVEL, np.array(self.offset_frd_m))


# --- Twists across rigidly attached frames, the multirotor's 4 DoF, flow de-rotation ---------


def velocity_twist_matrix(T_a_b: np.ndarray) -> np.ndarray:
    """The 6x6 velocity twist transform ``V_a_b`` (ViSP's ``aVb``) of a rigid mount ``T_a_b``.

    For frames a and b fixed to one rigid body, ``V_a_b @ (v_b, w_b)`` is the same motion
    expressed at a's origin in a's axes: ``w_a = R_a_b w_b``,
    ``v_a = R_a_b v_b + t_a_b x (R_a_b w_b)``, i.e. ``[[R, skew(t) R], [0, R]]``.
    Twists are ordered (vx, vy, vz, wx, wy, wz).
    """
    T = np.asarray(T_a_b, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(
            f"velocity_twist_matrix: T_a_b must be a finite 4x4 matrix, got shape {T.shape}"
        )
    R, t = T[:3, :3], T[:3, 3]
    V = np.zeros((6, 6))
    V[:3, :3] = R
    V[:3, 3:] = skew(t) @ R
    V[3:, 3:] = R
    return V


# Body DoF a multirotor takes as a command, as columns of the 6-DoF body twist:
# (vx, vy, vz, yaw_rate) -> (vx, vy, vz, 0, 0, yaw_rate), FRD axes (yaw rate about z down).
MULTIROTOR_DOF_SELECTION = np.array(
    [
        [1.0, 0.0, 0.0, 0.0],
        [0.0, 1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0, 0.0],
        [0.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 0.0],
        [0.0, 0.0, 0.0, 1.0],
    ]
)


def multirotor_jacobian(
    T_body_cam: np.ndarray, R_level_body: np.ndarray | None = None
) -> np.ndarray:
    """The 6x4 Jacobian ``J_cam_dof``: (vx, vy, vz, yaw_rate) -> camera twist (v_cam, w_cam).

    The four commanded DoF are taken in the yaw-aligned level frame (what PX4's BODY_NED
    velocity and yaw rate mean): ``R_level_body`` is the vehicle's current roll/pitch
    (``euler_to_matrix(roll, pitch, 0)``); ``None`` means a level body, where the level frame
    and body FRD coincide. ``J = V_cam_level @ S``, with ``S`` the DoF selection and
    ``V_cam_level`` the twist transform of ``T_level_cam = R_level_body * T_body_cam``
    (ViSP's ``cVe * eJe``). Roll and pitch rates are not commanded: their image motion is
    left to :func:`derotate_flow`.
    """
    T_bc = np.asarray(T_body_cam, dtype=np.float64)
    if T_bc.shape != (4, 4):
        raise ValueError(f"multirotor_jacobian: T_body_cam must be 4x4, got shape {T_bc.shape}")
    T_level_cam = T_bc
    if R_level_body is not None:
        R_lb = np.asarray(R_level_body, dtype=np.float64)
        if R_lb.shape != (3, 3):
            raise ValueError(
                f"multirotor_jacobian: R_level_body must be 3x3, got shape {R_lb.shape}"
            )
        T_level_cam = make_transform(R_lb, np.zeros(3)) @ T_bc
    V_cam_level = velocity_twist_matrix(invert_transform(T_level_cam))
    return V_cam_level @ MULTIROTOR_DOF_SELECTION


def rotation_homography(K: np.ndarray | Intrinsics, R_a_b: np.ndarray) -> np.ndarray:
    """``H = K R_a_b K^-1``: where a pixel of camera b lands in camera a after a pure rotation."""
    Km = K.K if isinstance(K, Intrinsics) else np.asarray(K, dtype=np.float64)
    if Km.shape != (3, 3):
        raise ValueError(f"rotation_homography: K must be Intrinsics or 3x3, got shape {Km.shape}")
    return Km @ np.asarray(R_a_b, dtype=np.float64) @ np.linalg.inv(Km)


def derotate_flow(
    uv_px: np.ndarray, K: np.ndarray | Intrinsics, R_src_dst: np.ndarray
) -> np.ndarray:
    """Remove from a dense flow src -> dst the image motion of the camera rotation between them.

    ``uv_px[y, x]`` (HxWx2, pixels) is where pixel (x, y) of the src image went in the dst
    image; ``R_src_dst`` rotates vectors from the dst camera frame into the src camera frame
    (e.g. ``R_prev_cur`` from the autopilot attitude, with src = prev, dst = cur). Each matched
    dst pixel is mapped back by the exact rotation homography ``K R_src_dst K^-1``, so what is
    left is the flow a camera that kept the src orientation would have seen: translation only.
    """
    uv = np.asarray(uv_px)
    if uv.ndim != 3 or uv.shape[2] != 2:
        raise ValueError(f"derotate_flow: uv_px must be HxWx2, got shape {uv.shape}")
    R = np.asarray(R_src_dst, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError(
            f"derotate_flow: R_src_dst must be a finite 3x3 matrix, got shape {R.shape}"
        )
    h, w = uv.shape[:2]
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    out = derotate_flow_at(xs, ys, uv, K, R)
    return out.astype(uv.dtype) if np.issubdtype(uv.dtype, np.floating) else out


def derotate_flow_at(
    u_px: np.ndarray,
    v_px: np.ndarray,
    uv_px: np.ndarray,
    K: np.ndarray | Intrinsics,
    R_src_dst: np.ndarray,
) -> np.ndarray:
    """:func:`derotate_flow` for sampled pixels: ``uv_px[..., :]`` is the flow at (u_px, v_px)."""
    u = np.asarray(u_px, dtype=np.float64)
    v = np.asarray(v_px, dtype=np.float64)
    uv = np.asarray(uv_px, dtype=np.float64)
    if uv.shape != u.shape + (2,) or u.shape != v.shape:
        raise ValueError(
            f"derotate_flow_at: expected u_px, v_px of one shape S and uv_px of S + (2,), got "
            f"{u.shape}, {v.shape}, {uv.shape}"
        )
    H = rotation_homography(K, R_src_dst)
    qx = u + uv[..., 0]
    qy = v + uv[..., 1]
    den = H[2, 0] * qx + H[2, 1] * qy + H[2, 2]
    out = np.empty(uv.shape, dtype=np.float64)
    out[..., 0] = (H[0, 0] * qx + H[0, 1] * qy + H[0, 2]) / den - u
    out[..., 1] = (H[1, 0] * qx + H[1, 1] * qy + H[1, 2]) / den - v
    return out
