"""Rendering with the real K (real PyBullet) and the camera on Zenoh (real sessions, loopback)."""

from __future__ import annotations

import threading
import time
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np
import pybullet as pb
import pytest

from i2s_flight.frames import CameraMount, euler_to_matrix, matrix_to_quat
from i2s_flight.link import keys
from i2s_flight.link.codec import decode_frame, encode_pose
from i2s_flight.link.config import ZenohSettings, open_session
from sitl.camera import CameraRenderer, CameraSpec, T_ned_cam, pose_from_T
from sitl.camera_service import CameraPublisher, RenderError, RenderQueryable, request_render
from sitl.world import build_world, ned_to_enu

LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
PORT = 17511


def _client():
    return pb.connect(pb.DIRECT)


@pytest.fixture(scope="module")
def door():
    cid = _client()
    w = build_world("door-easy", 3, cid)
    yield w
    pb.disconnect(physicsClientId=cid)


@pytest.fixture(scope="module")
def plain():
    cid = _client()
    w = build_world("plain", 1, cid)
    yield w
    pb.disconnect(physicsClientId=cid)


def _start_pose(spec: CameraSpec) -> np.ndarray:
    return T_ned_cam(np.array([0.0, 0.0, -1.2]), LEVEL, spec.mount)


def test_spec_intrinsics_and_mount():
    spec = CameraSpec(width=320, height=240, vfov_deg=60.0)
    K = spec.intrinsics
    assert (K.cx, K.cy) == (159.5, 119.5)
    assert K.fy == pytest.approx(120 / np.tan(np.radians(30)))
    T = T_ned_cam(np.array([1.0, 2.0, -3.0]), LEVEL, CameraMount(offset_frd_m=(0.1, 0.0, 0.0)))
    np.testing.assert_allclose(T[:3, 2], [1, 0, 0], atol=1e-12)  # optical axis = north
    np.testing.assert_allclose(T[:3, 0], [0, 1, 0], atol=1e-12)  # image x = east
    np.testing.assert_allclose(T[:3, 3], [1.1, 2.0, -3.0])
    with pytest.raises(ValueError, match="near_m"):
        CameraSpec(near_m=0.0)


def test_same_seed_and_pose_give_identical_bytes_across_clients():
    spec = CameraSpec(width=128, height=128)
    images = []
    for _ in range(2):
        cid = _client()
        w = build_world("door-easy", 5, cid)
        rgb, depth = CameraRenderer(w, spec).render(_start_pose(spec))
        images.append((rgb.tobytes(), depth.tobytes()))
        pb.disconnect(physicsClientId=cid)
    assert images[0] == images[1]


def test_different_seeds_give_different_images(door):
    spec = CameraSpec(width=128, height=128)
    cid = _client()
    other = build_world("door-easy", 6, cid)
    a = CameraRenderer(door, spec).render(_start_pose(spec))[0]
    b = CameraRenderer(other, spec).render(_start_pose(spec))[0]
    pb.disconnect(physicsClientId=cid)
    assert np.abs(a.astype(int) - b.astype(int)).mean() > 20


@pytest.mark.parametrize("size", [(256, 256), (320, 240), (128, 128)])
def test_marker_lands_where_K_says(plain, size):
    """A small sphere at a known NED point: its pixel centroid is K T^-1 p (< 0.5 px) and
    the depth at its centre is its front surface along the optical axis."""
    spec = CameraSpec(width=size[0], height=size[1])
    r = CameraRenderer(plain, spec)
    K = spec.intrinsics.K
    T = T_ned_cam(
        np.array([0.0, 0.0, -1.5]), matrix_to_quat(euler_to_matrix(0.1, 0.35, 0.2)), spec.mount
    )
    rng = np.random.default_rng(size[0])
    radius = 0.06 * max(1.0, 256 / size[0])
    cid = plain.client_id
    for _ in range(3):
        Z = rng.uniform(2.0, 4.0)
        p_cam = np.array([rng.uniform(-0.4, 0.4) * Z, rng.uniform(-0.4, 0.0) * Z, Z])
        p_ned = (T @ np.append(p_cam, 1.0))[:3]
        vs = pb.createVisualShape(
            pb.GEOM_SPHERE, radius=radius, rgbaColor=[1, 0, 0, 1], physicsClientId=cid
        )
        body = pb.createMultiBody(
            0, -1, vs, basePosition=ned_to_enu(p_ned).tolist(), physicsClientId=cid
        )
        try:
            rgb, depth = r.render(T)
        finally:
            pb.removeBody(body, physicsClientId=cid)
        vv, uu = np.nonzero(depth < Z + 2 * radius)
        assert len(uu) > 10
        expected = K @ p_cam
        expected = expected[:2] / expected[2]
        assert abs(uu.mean() - expected[0]) < 0.5 and abs(vv.mean() - expected[1]) < 0.5
        d = depth[int(round(expected[1])), int(round(expected[0]))]
        assert d == pytest.approx(Z - radius, abs=0.02)  # sphere tessellation: < 2 cm
        assert rgb[int(round(expected[1])), int(round(expected[0])), 0] > 100  # red


def test_depth_is_metric_along_the_optical_axis(plain):
    """On the ground plane, depth matches the ray/plane intersection to 0.1 %."""
    spec = CameraSpec(width=128, height=128)
    r = CameraRenderer(plain, spec)
    T = T_ned_cam(
        np.array([1.0, -2.0, -1.3]), matrix_to_quat(euler_to_matrix(0.05, -0.4, 0.7)), spec.mount
    )
    _, depth = r.render(T)
    u, v = np.meshgrid(np.arange(128), np.arange(128))
    rays = np.linalg.inv(spec.intrinsics.K) @ np.stack([u.ravel(), v.ravel(), np.ones(u.size)])
    down = (T[:3, :3] @ rays)[2].reshape(128, 128)
    with np.errstate(divide="ignore"):
        z = np.where(down > 0, -T[2, 3] / down, np.inf)
    floor = z < 20
    assert floor.mean() > 0.5
    np.testing.assert_allclose(depth[floor], z[floor], rtol=1e-3)
    assert np.all(depth[z > 45] == pytest.approx(spec.far_m))  # sky: the far plane


def test_wall_depth_in_the_door_world(door):
    spec = CameraSpec(width=128, height=128)
    rgb, depth = CameraRenderer(door, spec).render(_start_pose(spec))
    assert door.door is not None
    wall_face = (
        door.door.center_ned_m[0] - door.door.wall_thickness_m / 2 - spec.mount.offset_frd_m[0]
    )
    K = spec.intrinsics
    c = door.door.center_ned_m
    # At camera height, 0.3 m beside the opening: the wall pier, flat, facing the camera.
    for y in (c[1] - door.door.width_m / 2 - 0.3, c[1] + door.door.width_m / 2 + 0.3):
        u = int(round(K.cx + K.fx * y / wall_face))
        assert depth[int(K.cy), u] == pytest.approx(wall_face, abs=1e-3)
    # Through the opening: further than the wall.
    u = int(round(K.cx + K.fx * c[1] / wall_face))
    assert depth[int(K.cy), u] > wall_face + 1.0


def test_collision_probe_never_shows_in_images(door):
    spec = CameraSpec(width=128, height=128)
    r = CameraRenderer(door, spec)
    T = _start_pose(spec)
    before = r.render(T)[0]
    door.vehicle_collision(np.array([0.0, 0.0, -1.2]), LEVEL)  # probe passes by the camera
    after = r.render(T)[0]
    np.testing.assert_array_equal(before, after)


def test_render_is_thread_safe(door):
    spec = CameraSpec(width=96, height=96)
    r = CameraRenderer(door, spec)
    poses = [T_ned_cam(np.array([0.1 * k, 0.0, -1.0]), LEVEL, spec.mount) for k in range(6)]
    serial = [r.render(T)[0] for T in poses]
    stop = threading.Event()

    def collide() -> None:  # PyBullet calls from a third thread, too
        while not stop.is_set():
            door.vehicle_collision(np.array([1.0, 0.0, -1.0]), LEVEL)

    t = threading.Thread(target=collide)
    t.start()
    try:
        with ThreadPoolExecutor(3) as ex:
            parallel = list(ex.map(lambda T: r.render(T)[0], poses * 2))
    finally:
        stop.set()
        t.join()
    for k, img in enumerate(parallel):
        np.testing.assert_array_equal(img, serial[k % len(poses)])


def test_door_scene_is_textured_enough_for_optical_flow(door):
    """A 3 cm sideways step: DIS flow agrees with the flow the true depth predicts."""
    spec = CameraSpec(width=256, height=256)
    r = CameraRenderer(door, spec)
    T0 = _start_pose(spec)
    T1 = T0.copy()
    T1[:3, 3] += T0[:3, 0] * 0.03  # along the camera's x axis
    a, depth = r.render(T0)
    b, _ = r.render(T1)
    grey = [cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in (a, b)]
    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)  # type: ignore[attr-defined]
    flow = dis.calc(grey[0], grey[1], None)
    predicted_u = -spec.intrinsics.fx * 0.03 / depth
    err = np.hypot(flow[..., 0] - predicted_u, flow[..., 1])
    # Away from depth edges (occlusions, where no flow is right) and the image border.
    edges = cv2.dilate(
        (np.abs(cv2.Laplacian(np.log(depth), cv2.CV_32F)) > 0.02).astype(np.uint8), np.ones((9, 9))
    )
    keep = edges == 0
    keep[:8], keep[-8:], keep[:, :8], keep[:, -8:] = False, False, False, False
    assert keep.mean() > 0.6
    assert np.median(err[keep]) < 0.15 and (err[keep] < 0.5).mean() > 0.9


# ---------------------------------------------------------------------------- Zenoh


@pytest.fixture(scope="module")
def sessions():
    sim = open_session(ZenohSettings.server(f"tcp/127.0.0.1:{PORT}"))
    app = open_session(ZenohSettings.client(f"tcp/127.0.0.1:{PORT}"))
    yield sim, app
    app.close()
    sim.close()


def test_frames_cross_zenoh_with_their_K_and_stamps(door, sessions):
    sim, app = sessions
    spec = CameraSpec(name="front", width=64, height=48)
    r = CameraRenderer(door, spec)
    got: list = []
    sub = app.declare_subscriber(
        keys.camera("uav1", "front"), lambda s: got.append(decode_frame(s.payload.to_bytes()))
    )
    pub = CameraPublisher(sim, "uav1", spec)
    try:
        T = _start_pose(spec)
        deadline = time.monotonic() + 5.0
        k = 0
        while len(got) < 3 and time.monotonic() < deadline:  # until the route is up
            pub.publish(r.render_frame(T, stamp_s=0.5 + k / 30.0, index=k))
            k += 1
            time.sleep(0.02)
    finally:
        pub.close()
        sub.undeclare()
    assert len(got) >= 3
    f = got[-1]
    assert f.intrinsics == spec.intrinsics and f.rgb.shape == (48, 64, 3)
    assert f.stamp_s == pytest.approx(0.5 + f.index / 30.0)
    assert [g.index for g in got] == sorted(g.index for g in got)
    assert f.pose_true is not None and f.depth_m is not None
    np.testing.assert_allclose(f.pose_true.p_m, T[:3, 3])
    np.testing.assert_array_equal(f.rgb, r.render(T)[0])
    with pytest.raises(ValueError, match="64x48"):
        pub2 = CameraPublisher(sim, "uav1", CameraSpec(name="front", width=32, height=32))
        try:
            pub2.publish(r.render_frame(T, stamp_s=0.0))
        finally:
            pub2.close()


def test_render_queryable_matches_a_direct_render_and_refuses_garbage(door, sessions):
    sim, app = sessions
    spec = CameraSpec(name="front", width=64, height=64)
    r = CameraRenderer(door, spec)
    q = RenderQueryable(sim, "uav1", r, clock=lambda: 12.25)
    try:
        T = T_ned_cam(
            np.array([0.5, 0.2, -1.1]), matrix_to_quat(euler_to_matrix(0, 0.1, 0.2)), spec.mount
        )
        frame = None
        deadline = time.monotonic() + 5.0
        while frame is None and time.monotonic() < deadline:
            try:
                frame = request_render(app, "uav1", "front", T, timeout_s=1.0)
            except TimeoutError:
                time.sleep(0.05)
        assert frame is not None
        rgb, depth = r.render(T)
        np.testing.assert_array_equal(frame.rgb, rgb)
        assert frame.depth_m is not None
        np.testing.assert_array_equal(frame.depth_m, depth)
        assert frame.stamp_s == 12.25 and frame.intrinsics == spec.intrinsics
        assert frame.pose_true is not None
        np.testing.assert_allclose(frame.pose_true.p_m, T[:3, 3])

        key = keys.render("uav1", "front")
        wrong_frames = encode_pose(pose_from_T(T, parent="enu", child="camera"))
        for payload in (b"\x00garbage", wrong_frames, None):
            replies = list(app.get(key, payload=payload, timeout=2.0))
            assert len(replies) == 1 and replies[0].ok is None
            message = replies[0].err.payload.to_string()
            assert "PayloadError" in message
        assert q.refused == 3 and q.served >= 1
        # The queryable survived: it still answers.
        assert request_render(app, "uav1", "front", T).rgb.shape == (64, 64, 3)
        with pytest.raises(RenderError, match="magic"):
            _raise_for_garbage(app)
    finally:
        q.close()


def _raise_for_garbage(app) -> None:
    for reply in app.get(keys.render("uav1", "front"), payload=b"I2SXjunkjunk", timeout=2.0):
        if reply.ok is None:
            raise RenderError(reply.err.payload.to_string())


def test_request_render_times_out_without_a_simulator(sessions):
    _, app = sessions
    with pytest.raises(TimeoutError, match="nobody|no reply"):
        request_render(app, "ghost", "front", np.eye(4), timeout_s=0.3)
