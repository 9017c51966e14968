"""The twist transform, the multirotor's 6x4 Jacobian, DofSpec and flow de-rotation."""

from __future__ import annotations

import numpy as np
import pytest

from i2s_flight.frames import (
    CameraMount,
    derotate_flow,
    derotate_flow_at,
    euler_to_matrix,
    invert_transform,
    make_transform,
    multirotor_jacobian,
    skew,
    velocity_twist_matrix,
)
from i2s_flight.servo.dof import DofSpec, body_command_from_twist, camera_twist_to_body
from i2s_flight.types import Intrinsics, Twist
from sitl.kinematic_sim import se3_exp, so3_exp

H_FD = 1e-6


def vee(S: np.ndarray) -> np.ndarray:
    return np.array([S[2, 1], S[0, 2], S[1, 0]])


def camera_twist_fd(pose_at: object, h: float = H_FD) -> np.ndarray:
    """Camera twist (in the camera frame) from a pose trajectory ``pose_at(t)``, central FD."""
    Tp, Tm, T0 = pose_at(h), pose_at(-h), pose_at(0.0)  # type: ignore[operator]
    R0 = T0[:3, :3]
    v = R0.T @ (Tp[:3, 3] - Tm[:3, 3]) / (2 * h)
    w = vee(R0.T @ (Tp[:3, :3] - Tm[:3, :3]) / (2 * h))
    return np.concatenate([v, w])


MOUNTS = [
    CameraMount(),
    CameraMount(pitch_up_deg=20.0, offset_frd_m=(0.12, 0.03, -0.05)),
    CameraMount(pitch_up_deg=-35.0, offset_frd_m=(0.0, -0.1, 0.08)),
]


@pytest.mark.parametrize("mount", MOUNTS)
def test_twist_transform_matches_moving_a_body_with_the_camera_mounted(mount: CameraMount) -> None:
    rng = np.random.default_rng(0)
    T_bc = mount.T_body_cam
    T_wb0 = make_transform(so3_exp(rng.normal(size=3)), rng.normal(size=3))
    V_cam_body = velocity_twist_matrix(invert_transform(T_bc))
    for _ in range(5):
        xi_b = rng.normal(size=6)  # body twist in the body frame
        v_cam = camera_twist_fd(lambda t, xi_b=xi_b: T_wb0 @ se3_exp(xi_b * t) @ T_bc)
        np.testing.assert_allclose(V_cam_body @ xi_b, v_cam, atol=1e-6)
        # and back: the camera twist carried to the body
        np.testing.assert_allclose(camera_twist_to_body(v_cam, T_bc), xi_b, atol=1e-6)


def test_twist_transform_structure_and_inverse() -> None:
    T = CameraMount(pitch_up_deg=10.0, offset_frd_m=(0.1, 0.2, 0.3)).T_body_cam
    V = velocity_twist_matrix(T)
    np.testing.assert_allclose(V[:3, :3], T[:3, :3])
    np.testing.assert_allclose(V[:3, 3:], skew(T[:3, 3]) @ T[:3, :3])
    np.testing.assert_allclose(V[3:, :3], 0.0)
    np.testing.assert_allclose(
        V @ velocity_twist_matrix(invert_transform(T)), np.eye(6), atol=1e-12
    )


@pytest.mark.parametrize("mount", MOUNTS)
@pytest.mark.parametrize("tilt", [(0.0, 0.0), (0.15, -0.25), (-0.3, 0.1)])
def test_multirotor_jacobian_matches_finite_differences(
    mount: CameraMount, tilt: tuple[float, float]
) -> None:
    """(vx, vy, vz, yaw_rate) in the yaw-aligned level frame -> camera twist, at a tilt."""
    rng = np.random.default_rng(1)
    T_bc = mount.T_body_cam
    R_lb = euler_to_matrix(tilt[0], tilt[1], 0.0)
    yaw0, p0 = 0.7, np.array([1.0, 2.0, -3.0])
    J = multirotor_jacobian(T_bc, None if tilt == (0.0, 0.0) else R_lb)
    assert J.shape == (6, 4)
    for _ in range(5):
        q = rng.normal(size=4)

        def pose_at(t: float, q: np.ndarray = q) -> np.ndarray:
            # the level frame translates with R_world_level v and yaws at q[3]; the tilt holds
            R_wl = euler_to_matrix(0.0, 0.0, yaw0 + q[3] * t)
            p = p0 + euler_to_matrix(0.0, 0.0, yaw0) @ q[:3] * t
            return make_transform(R_wl @ R_lb, p) @ T_bc

        np.testing.assert_allclose(J @ q, camera_twist_fd(pose_at), atol=1e-6)


def test_level_jacobian_is_twist_transform_times_selection() -> None:
    T_bc = MOUNTS[1].T_body_cam
    V = velocity_twist_matrix(invert_transform(T_bc))
    J = multirotor_jacobian(T_bc)
    np.testing.assert_allclose(J, V[:, [0, 1, 2, 5]], atol=1e-12)
    # level forward camera at the body origin: forward is camera z, right is camera x, down
    # is camera y, so a yaw rate (about FRD z) is a rotation about camera y
    J0 = multirotor_jacobian(CameraMount(offset_frd_m=(0.0, 0.0, 0.0)).T_body_cam)
    np.testing.assert_allclose(J0[:, 0], [0, 0, 1, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(J0[:, 1], [1, 0, 0, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(J0[:, 2], [0, 1, 0, 0, 0, 0], atol=1e-12)
    np.testing.assert_allclose(J0[:, 3], [0, 0, 0, 0, 1, 0], atol=1e-12)


def test_dofspec_camera6_and_multirotor4() -> None:
    c6 = DofSpec.camera6()
    assert c6.n_dof == 6 and c6.twist_frame == "camera"
    np.testing.assert_allclose(c6.jacobian(), np.eye(6))
    tw = c6.to_twist(np.arange(6.0))
    assert tw.frame == "camera"
    np.testing.assert_allclose(tw.as_vector(), np.arange(6.0))

    mount = MOUNTS[1]
    m4 = DofSpec.multirotor4(mount.T_body_cam)
    assert m4.n_dof == 4 and m4.twist_frame == "body_frd"
    q = np.array([0.3, -0.2, 0.1, 0.25])
    tw = m4.to_twist(q)
    assert tw.frame == "body_frd"
    np.testing.assert_allclose(tw.v_m_s, q[:3])
    np.testing.assert_allclose(tw.w_rad_s, [0.0, 0.0, 0.25])
    np.testing.assert_allclose(m4.camera_twist(q), multirotor_jacobian(mount.T_body_cam) @ q)
    # a camera twist the vehicle can make projects back onto its DoF exactly
    np.testing.assert_allclose(m4.project_camera_twist(m4.camera_twist(q)), q, atol=1e-12)
    cmd = body_command_from_twist(tw, stamp_s=2.0, source="rtvs")
    np.testing.assert_allclose(cmd.v_level_frd_m_s, q[:3])
    assert cmd.yaw_rate_rad_s == pytest.approx(0.25) and cmd.source == "rtvs"


def test_dofspec_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="kind"):
        DofSpec("hexapod6")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="4x4"):
        DofSpec("multirotor4", np.eye(3))
    bad = np.eye(4)
    bad[:3, :3] = np.diag([1.0, 1.0, -1.0])
    with pytest.raises(ValueError, match="proper rotation"):
        DofSpec("multirotor4", bad)
    with pytest.raises(ValueError, match="shape"):
        DofSpec.multirotor4().to_twist(np.zeros(6))
    with pytest.raises(ValueError, match="non-finite"):
        DofSpec.camera6().to_twist(np.array([0, 0, np.nan, 0, 0, 0]))
    with pytest.raises(ValueError, match="body_frd"):
        body_command_from_twist(Twist.zero("camera"))
    with pytest.raises(ValueError, match="yaw rate"):
        body_command_from_twist(Twist(np.zeros(3), np.array([0.1, 0.0, 0.0]), "body_frd"))


K = Intrinsics.from_fov(64, 48, 60.0)


def _project(P_c: np.ndarray) -> np.ndarray:
    return np.stack([K.fx * P_c[:, 0] / P_c[:, 2] + K.cx, K.fy * P_c[:, 1] / P_c[:, 2] + K.cy], 1)


def test_derotate_flow_removes_rotation_exactly() -> None:
    """Points seen from src, then from dst (rotated + translated): de-rotating the flow with
    R_src_dst leaves the flow a camera that only translated would have seen."""
    rng = np.random.default_rng(2)
    h, w = K.height, K.width
    u, v = np.meshgrid(np.arange(w, dtype=float), np.arange(h, dtype=float))
    Z = rng.uniform(1.0, 4.0, size=(h, w))
    P_src = np.stack([(u - K.cx) / K.fx * Z, (v - K.cy) / K.fy * Z, Z], -1).reshape(-1, 3)
    R_src_dst = so3_exp(np.array([0.05, -0.08, 0.03]))
    t_src_dst = np.array([0.05, -0.02, 0.1])  # dst camera origin in src
    # dst sees P_dst = R_dst_src (P_src - t)
    P_dst = (P_src - t_src_dst) @ R_src_dst
    uv_src = np.stack([u, v], -1).reshape(-1, 2)
    flow = (_project(P_dst) - uv_src).reshape(h, w, 2)
    # expected: a dst camera with the src orientation: P' = P_src - t
    expected = (_project(P_src - t_src_dst) - uv_src).reshape(h, w, 2)
    out = derotate_flow(flow, K, R_src_dst)
    np.testing.assert_allclose(out, expected, atol=1e-9)
    # pure rotation: nothing left
    P_rot = P_src @ R_src_dst
    flow_rot = (_project(P_rot) - uv_src).reshape(h, w, 2)
    np.testing.assert_allclose(derotate_flow(flow_rot, K.K, R_src_dst), 0.0, atol=1e-9)
    # sampled version agrees with the dense one
    idx = rng.integers(0, h * w, size=20)
    got = derotate_flow_at(uv_src[idx, 0], uv_src[idx, 1], flow.reshape(-1, 2)[idx], K, R_src_dst)
    np.testing.assert_allclose(got, expected.reshape(-1, 2)[idx], atol=1e-9)


def test_derotate_flow_rejects_bad_input() -> None:
    with pytest.raises(ValueError, match="HxWx2"):
        derotate_flow(np.zeros((4, 4)), K, np.eye(3))
    with pytest.raises(ValueError, match="3x3"):
        derotate_flow(np.zeros((4, 4, 2)), K, np.eye(4))
    with pytest.raises(ValueError, match="finite"):
        derotate_flow(np.zeros((4, 4, 2)), K, np.full((3, 3), np.nan))
    with pytest.raises(ValueError, match="shape"):
        derotate_flow_at(np.zeros(3), np.zeros(3), np.zeros((4, 2)), K, np.eye(3))


def _expm_series(M: np.ndarray, terms: int = 40) -> np.ndarray:
    out, term = np.eye(M.shape[0]), np.eye(M.shape[0])
    for k in range(1, terms):
        term = term @ M / k
        out = out + term
    return out


def test_kinematic_sim_integrates_twists_exactly() -> None:
    """The kinematic camera's SE(3) exponential, and a body_frd twist applied through the mount."""
    from sitl.kinematic_sim import KinematicCamera

    rng = np.random.default_rng(3)
    for _ in range(3):
        xi = rng.normal(size=6) * 0.5
        hat = np.zeros((4, 4))
        hat[:3, :3], hat[:3, 3] = skew(xi[3:]), xi[:3]
        np.testing.assert_allclose(se3_exp(xi), _expm_series(hat), atol=1e-12)
    mount = MOUNTS[1]
    T0 = make_transform(np.eye(3), np.array([1.0, 2.0, -1.5])) @ mount.T_body_cam
    cam = KinematicCamera(lambda T: (np.zeros((4, 4, 3), np.uint8), np.ones((4, 4), np.float32)),
                          Intrinsics.from_fov(4, 4, 60.0), T0, dt_s=0.1, T_body_cam=mount.T_body_cam)  # fmt: skip
    q = np.array([0.4, -0.2, 0.1, 0.3])
    cam.apply(DofSpec.multirotor4(mount.T_body_cam).to_twist(q))
    T_wb = cam.T_world_cam @ invert_transform(mount.T_body_cam)
    np.testing.assert_allclose(
        T_wb[:3, :3] @ np.array([0.0, 0.0, 1.0]), [0.0, 0.0, 1.0], atol=1e-12
    )
    yaw = np.arctan2(T_wb[1, 0], T_wb[0, 0])
    assert yaw == pytest.approx(0.03)
    # to first order the camera moved by J q dt
    cam2 = KinematicCamera(cam.render, cam.intrinsics, T0, dt_s=1e-6, T_body_cam=mount.T_body_cam)
    cam2.apply(DofSpec.multirotor4(mount.T_body_cam).to_twist(q))
    d = invert_transform(T0) @ cam2.T_world_cam
    v_cam = np.r_[d[:3, 3], vee(d[:3, :3] - d[:3, :3].T) / 2] / 1e-6
    np.testing.assert_allclose(v_cam, multirotor_jacobian(mount.T_body_cam) @ q, atol=1e-5)
    with pytest.raises(ValueError, match="body_frd"):
        KinematicCamera(cam.render, cam.intrinsics, T0).apply(Twist.zero("body_frd"))
