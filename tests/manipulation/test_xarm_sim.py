"""The simulated xArm6 (real PyBullet): cameras whose K and true pose agree with the
rendered pixels, twists that move the camera as commanded, joint limits, collisions,
determinism and input checks. One simulator for the module (URDF load ~0.3 s)."""

from __future__ import annotations

import time

import numpy as np
import pytest

from manipulation.arm import Arm
from manipulation.poses import look_at, matrix_to_rotvec
from manipulation.xarm_model import READY_Q
from manipulation.xarm_sim import XArmSim

pytest.importorskip("pybullet")

DT = 1.0 / 30.0


@pytest.fixture(scope="module")
def sim():
    s = XArmSim("red_cube", 3)
    yield s
    s.close()


def _cube(sim: XArmSim) -> dict:
    return next(o for o in sim.world_info()["objects"] if o["name"] == "red_cube")


def _move(sim: XArmSim, v_cam: list[float], seconds: float) -> None:
    for _ in range(round(seconds / DT)):
        sim.apply_cam_twist(np.array(v_cam, dtype=float), DT)


def test_is_an_arm_with_frames_stamped_and_counted(sim: XArmSim) -> None:
    sim.reset("red_cube", 3)
    assert isinstance(sim, Arm) and sim.n_joints == 6
    a, b = sim.render("wrist"), sim.render("wrist")
    o = sim.render("overhead")
    assert (b.index, o.index) == (a.index + 1, 0)
    assert a.rgb.shape == (128, 128, 3) and a.pose_true is not None and o.pose_true is not None
    assert (a.pose_true.parent, a.pose_true.child, o.pose_true.child) == (
        "base",
        "cam_wrist",
        "cam_overhead",
    )
    np.testing.assert_allclose(a.pose_true.p_m, sim.T_base_cam()[:3, 3], atol=1e-9)
    sim.apply_cam_twist(np.zeros(6), DT)
    c = sim.render("wrist")
    assert c.stamp_s == pytest.approx(DT) and c.stamp_s > a.stamp_s
    at = sim.render_at(sim.T_base_cam_goal)
    assert sim.render("wrist").index == c.index + 1  # render_at leaves the live count alone
    assert at.pose_true is not None
    np.testing.assert_allclose(at.pose_true.p_m, sim.T_base_cam_goal[:3, 3], atol=1e-9)


def test_pixels_agree_with_K_and_pose(sim: XArmSim) -> None:
    """The red cube's top centre, projected with K and the true pose from a view where it
    is off-centre, lands on red pixels at the right depth; table pixels back-project to
    the table plane (z = 0)."""
    sim.reset("red_cube", 3)
    cube = _cube(sim)
    top = np.array(cube["p_m"]) + [0.0, 0.0, cube["size_m"][2] / 2.0]
    p_cam = top + np.array([-0.06, 0.05, 0.25])
    T = look_at(p_cam, top + np.array([0.05, -0.03, 0.0]), np.array([-1.0, 0.0, 0.0]))
    f = sim.render_at(T)
    assert f.depth_m is not None and f.pose_true is not None
    K = f.intrinsics.K
    p_c = T[:3, :3].T @ (top - T[:3, 3])
    u, v = (K @ p_c)[:2] / p_c[2]
    assert 20 < u < 108 and 20 < v < 108 and abs(u - 63.5) + abs(v - 63.5) > 10  # off-centre
    iu, iv = round(u), round(v)
    assert f.depth_m[iv, iu] == pytest.approx(p_c[2], abs=0.003)
    r, g, b = (int(c) for c in f.rgb[iv, iu])
    assert r > 1.5 * g and r > 1.5 * b, f"pixel at the projected cube top is {(r, g, b)}"
    # Back-project the overhead view: most pixels are table, at z = 0 in the base frame.
    o = sim.render("overhead")
    assert o.depth_m is not None and o.pose_true is not None
    vv, uu = np.mgrid[0:128:8, 0:128:8]
    rays = np.linalg.inv(o.intrinsics.K) @ np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)])
    pts = rays * o.depth_m[vv.ravel(), uu.ravel()]
    R_o = sim.T_base_overhead[:3, :3]
    z_base = (R_o @ pts + sim.T_base_overhead[:3, 3:4])[2]
    assert np.mean(np.abs(z_base) < 0.002) > 0.8


def test_twist_along_the_optical_axis_moves_5_cm(sim: XArmSim) -> None:
    sim.reset("red_cube", 3)
    T0 = sim.T_base_cam()
    _move(sim, [0.0, 0.0, 0.05, 0.0, 0.0, 0.0], 1.0)
    T1 = sim.T_base_cam()
    d = T1[:3, 3] - T0[:3, 3]
    assert d @ T0[:3, 2] == pytest.approx(0.05, abs=0.005)
    assert np.linalg.norm(d - (d @ T0[:3, 2]) * T0[:3, 2]) < 0.003
    assert np.degrees(np.linalg.norm(matrix_to_rotvec(T0[:3, :3].T @ T1[:3, :3]))) < 0.5
    assert sim.t_s == pytest.approx(1.0) and sim.state().limited == ()


def test_rotation_about_the_optical_axis(sim: XArmSim) -> None:
    sim.reset("red_cube", 3)
    T0 = sim.T_base_cam()
    _move(sim, [0.0, 0.0, 0.0, 0.0, 0.0, 0.3], 1.0)
    T1 = sim.T_base_cam()
    rv = matrix_to_rotvec(T0[:3, :3].T @ T1[:3, :3])  # in the start camera's axes
    np.testing.assert_allclose(rv, [0.0, 0.0, 0.3], atol=0.01)
    assert np.linalg.norm(T1[:3, 3] - T0[:3, 3]) < 0.005  # turns about its own centre


def test_joint_limit_clips_and_is_reported(sim: XArmSim) -> None:
    sim.reset("red_cube", 3)
    m = sim.model
    q = READY_Q.copy()
    q[5] = m.q_hi[5] - 0.05
    sim.set_joints(q)
    # The camera twist that joint 6 alone would make: the solver asks for dq = e6.
    T_cam, J = m.frame_and_jacobian(sim.T_tool_cam)
    R = T_cam[:3, :3]
    v_cam = 0.8 * np.concatenate([R.T @ J[:3, 5], R.T @ J[3:, 5]])
    sim.apply_cam_twist(v_cam, DT)
    assert "joint_limit" not in sim.state().limited
    for _ in range(10):
        sim.apply_cam_twist(v_cam, DT)
    st = sim.state()
    assert "joint_limit" in st.limited
    assert st.q_rad[5] == m.q_hi[5] and np.all(st.q_rad <= m.q_hi)
    sim.apply_cam_twist(-v_cam, DT)  # away from the limit: free again
    assert sim.state().limited == () and sim.state().q_rad[5] < m.q_hi[5]


def test_fast_twist_is_scaled_to_the_joint_speed_limit(sim: XArmSim) -> None:
    sim.reset("red_cube", 3)
    sim.apply_cam_twist(np.array([0.0, 0.0, 0.0, 0.0, 0.0, 5.0]), DT)
    st = sim.state()
    assert "joint_speed" in st.limited
    assert np.abs(st.dq_rad_s).max() <= sim.max_joint_speed_rad_s + 1e-9


def test_collision_with_the_table_is_detected_and_sticks(sim: XArmSim) -> None:
    sim.reset("red_cube", 3)
    q = READY_Q.copy()
    q[0] = np.radians(100.0)  # over bare table: the objects lie within +-50 deg
    sim.set_joints(q)
    assert sim.judge()["status"] == "running" and not sim.state().in_collision
    hit = None
    for k in range(150):  # down the optical axis at 0.15 m/s
        sim.apply_cam_twist(np.array([0.0, 0.0, 0.15, 0.0, 0.0, 0.0]), DT)
        if sim.state().in_collision:
            hit = k
            break
    assert hit is not None and "table" in sim.state().contacts
    _move(sim, [0.0, 0.0, -0.15, 0.0, 0.0, 0.0], 0.5)  # back up: no contact now ...
    assert not sim.state().in_collision
    j = sim.judge()  # ... but the episode stays failed
    assert j["status"] == "collision" and "table" in j["contacts"]
    sim.reset("red_cube", 3)
    assert sim.judge()["status"] == "running" and sim.judge()["contacts"] == []


def test_same_seed_same_bytes_other_seed_other_scene() -> None:
    a, b = XArmSim("sorter_round", 7), XArmSim("sorter_round", 7)
    try:
        assert a.world_info() == b.world_info()
        for cam in ("wrist", "overhead"):
            assert a.render(cam).rgb.tobytes() == b.render(cam).rgb.tobytes()
        for s in (a, b):
            _move(s, [0.02, -0.01, 0.03, 0.1, 0.0, -0.1], 0.5)
        assert a.T_base_cam().tobytes() == b.T_base_cam().tobytes()
        assert a.render("wrist").rgb.tobytes() == b.render("wrist").rgb.tobytes()
        b.reset("sorter_round", 8)
        assert a.render("overhead").rgb.tobytes() != b.render("overhead").rgb.tobytes()
        b.reset("sorter_round", 7)  # a reset client renders the seed as a fresh one does
        assert b.render("overhead").rgb.tobytes() == a.render("overhead").rgb.tobytes()
    finally:
        a.close()
        b.close()


def test_bad_input_is_refused_with_its_name(sim: XArmSim) -> None:
    sim.reset("red_cube", 3)
    T0 = sim.T_base_cam()
    with pytest.raises(ValueError, match="v_cam.*finite"):
        sim.apply_cam_twist(np.array([0.0, np.nan, 0.0, 0.0, 0.0, 0.0]), DT)
    with pytest.raises(ValueError, match="v_cam.*finite"):
        sim.apply_cam_twist(np.array([np.inf, 0.0, 0.0, 0.0, 0.0, 0.0]), DT)
    with pytest.raises(ValueError, match=r"v_cam must have shape \(6,\)"):
        sim.apply_cam_twist(np.zeros(3), DT)
    with pytest.raises(ValueError, match="dt_s"):
        sim.apply_cam_twist(np.zeros(6), 0.0)
    with pytest.raises(ValueError, match="camera"):
        sim.render("side")
    with pytest.raises(ValueError, match="T_base_cam"):
        sim.render_at(np.eye(3))
    with pytest.raises(KeyError, match="known: charger, red_cube, sorter_round"):
        sim.reset("blue_cube", 0)
    with pytest.raises(ValueError, match="seed"):
        sim.reset("red_cube", -1)
    assert sim.T_base_cam().tobytes() == T0.tobytes()  # nothing moved


def test_gripper_and_stop(sim: XArmSim) -> None:
    sim.reset("red_cube", 3)
    sim.set_gripper(True)
    assert sim.state().gripper_closed
    sim.apply_cam_twist(np.array([0.0, 0.0, 0.05, 0.0, 0.0, 0.0]), DT)
    assert np.abs(sim.state().dq_rad_s).max() > 0
    sim.stop()
    assert np.abs(sim.state().dq_rad_s).max() == 0
    sim.set_gripper(False)
    assert not sim.state().gripper_closed


def test_speed_per_call(sim: XArmSim) -> None:
    """Reported figures (machine-dependent, so bounds are loose): medians of 30 calls."""
    sim.reset("red_cube", 3)
    times: dict[str, list[float]] = {"apply": [], "wrist": [], "overhead": []}
    for _ in range(30):
        t = time.perf_counter()
        sim.apply_cam_twist(np.array([0.0, 0.0, 0.01, 0.0, 0.0, 0.0]), DT)
        times["apply"].append(time.perf_counter() - t)
        for cam in ("wrist", "overhead"):
            t = time.perf_counter()
            sim.render(cam)
            times[cam].append(time.perf_counter() - t)
    med = {k: 1e3 * float(np.median(v)) for k, v in times.items()}
    print(f"xarm_sim ms per call at 128 px: {med}")
    assert med["apply"] < 25 and med["wrist"] < 60
