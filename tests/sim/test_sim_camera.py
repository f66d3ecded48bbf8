"""Rendered camera: intrinsics and mount from the model, tag orientation, corner accuracy,
disturbances. Uses OpenCV's detector on real rendered frames (no bus)."""

from __future__ import annotations

import math

import cv2
import mujoco
import numpy as np
import pytest

from schemas import Header, Twist, Vector3
from services.sim.camera import CameraConfig, quat_wxyz_to_mat
from services.sim.disturbances import Disturbances, TagHide
from services.sim.simulator import Simulator
from services.sim.tags import official_tag_image, opencv_to_official
from services.sim.world import parse_world

TAGS = {"tags": [{"id": 0, "x": 0.0, "y": 0.0}, {"id": 18, "x": 0.9, "y": 0.45, "yaw_deg": 30.0},
                 {"id": 7, "x": -0.6, "y": 0.5, "yaw_deg": -70.0}, {"id": 42, "x": 0.4, "y": -0.7,
                                                                    "yaw_deg": 135.0}]}


def detector() -> cv2.aruco.ArucoDetector:
    p = cv2.aruco.DetectorParameters()
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    p.minDistanceToBorder = 0  # OpenCV 4.12/5.x miss ~3.7 % of clearly visible tags otherwise
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11), p)


def detect(img: np.ndarray) -> dict[int, np.ndarray]:
    corners, ids, _ = detector().detectMarkers(img)
    return {int(i): c.reshape(4, 2) for i, c in zip(np.asarray(ids).reshape(-1), corners, strict=True)}


@pytest.fixture(scope="module")
def sim():
    s = Simulator(world=parse_world(TAGS))
    yield s
    s.close()


def set_pose(sim: Simulator, x, y, z, roll=0.0, pitch=0.0, yaw=0.0) -> None:
    """Place the body anywhere (also tilted), bypassing the physics, for rendering."""
    q = np.zeros(4)
    # R = Rz(yaw) Ry(pitch) Rx(roll)
    qz, qy, qx = np.zeros(4), np.zeros(4), np.zeros(4)
    mujoco.mju_axisAngle2Quat(qz, np.array([0, 0, 1.0]), yaw)
    mujoco.mju_axisAngle2Quat(qy, np.array([0, 1.0, 0]), pitch)
    mujoco.mju_axisAngle2Quat(qx, np.array([1.0, 0, 0]), roll)
    mujoco.mju_mulQuat(q, qz, qy)
    mujoco.mju_mulQuat(q, q.copy(), qx)
    sim.data.qpos[0:3] = (x, y, z)
    sim.data.qpos[3:7] = q
    mujoco.mj_forward(sim.model, sim.data)


def test_camera_info_is_derived_from_the_model(sim):
    info = sim.camera_info()
    assert (info.width, info.height) == (640, 480)
    assert info.fx == pytest.approx(320 / math.tan(math.radians(50)))  # hfov 100 deg
    assert info.fx == info.fy and info.fx == pytest.approx(268.51, abs=0.01)
    assert (info.cx, info.cy) == (319.5, 239.5)
    m = info.mount
    assert (m.position.x, m.position.y, m.position.z) == pytest.approx((0.0, 0.0, -0.035))
    q = m.orientation
    r_body_opt = quat_wxyz_to_mat((q.w, q.x, q.y, q.z))
    # image right = body -y, image down = body -x (image-up = forward), optical axis = body -z
    assert r_body_opt == pytest.approx(np.array([[0, -1, 0], [-1, 0, 0], [0, 0, -1]]), abs=1e-12)
    # and the world pose of the optical frame agrees with MuJoCo's own camera frame
    set_pose(sim, 0.3, -0.2, 1.4, roll=0.1, pitch=-0.05, yaw=0.7)
    p_cam, r_world_opt = sim.camera_pose()
    cid = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_CAMERA, "downward")
    assert p_cam == pytest.approx(sim.data.cam_xpos[cid], abs=1e-12)
    r_mj = sim.data.cam_xmat[cid].reshape(3, 3)
    assert r_world_opt == pytest.approx(r_mj @ np.diag([1, -1, -1]), abs=1e-12)
    st = sim.state()
    assert st.camera.position.as_list() == pytest.approx(list(p_cam), abs=1e-12)


def test_texture_is_the_official_print():
    img = official_tag_image(0, cell_px=1)
    assert img.shape == (10, 10)
    assert (img[0, :] == 255).all() and (img[:, 0] == 255).all()  # white margin
    assert (img[1, 1:9] == 0).all() and (img[1:9, 1] == 0).all()  # black border
    cv_img = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11),
                                           0, 8, borderBits=1)
    assert (img[1:9, 1:9] == np.rot90(cv_img, 2)).all()


def test_yaw0_robot_sees_a_yaw0_tag_upright_and_corner_order(sim):
    set_pose(sim, 0.0, 0.0, 1.0)
    img = sim.render()
    found = detect(img)
    assert 0 in found
    official = opencv_to_official(found[0])  # OpenCV starts at the official bottom-right
    tl, tr, br, bl = official
    # upright: the print's top-left corner is the top-left one on screen
    assert tl[0] < tr[0] and tl[1] < bl[1] and br[0] > bl[0] and br[1] > tr[1]
    p_body, r_body = sim.body_pose()
    expected = sim.cam.project(np.array(sim.world.tag(0).corners_world()), r_body, p_body)
    assert np.abs(official - expected).max() < 1.0
    # the same with AprilTag's own library, when installed: its last corner is the print's top-left
    dets = [d for d in _raw_pupil(decimate=2.0).detect(img) if d.tag_id == 0]
    assert len(dets) == 1
    assert np.abs(dets[0].corners[3] - 0.5 - tl).max() < 1.0  # pupil is +0.5 px from OpenCV


def _raw_pupil(decimate: float):
    """pupil-apriltags' own Detector (its corner order and pixel convention, not ours), the one the
    backend keeps for the process: deleting one frees memory and then uses it (a CI run's pytest
    worker died of it here: "malloc(): mismatching next->prev_size", after this module's test)."""
    pytest.importorskip("pupil_apriltags")
    from services.detector.detect import _pupil_detector

    return _pupil_detector("36h11", 1, decimate, True)


POSES = [
    (0.0, 0.0, 1.0, 0.0, 0.0, 0.0),  # the goal: 1 m above tag 0
    (-0.2, 0.2, 1.4, 0.0, 0.0, math.radians(10)),  # thesis' small case start
    (-0.9, -0.5, 2.0, 0.0, 0.0, math.radians(18)),  # thesis' large case start
    (0.3, 0.1, 1.2, 0.0, 0.0, math.radians(-120)),
    (0.1, -0.3, 1.6, 0.08, -0.12, math.radians(75)),  # tilted
    (0.5, 0.3, 0.9, -0.1, 0.05, math.radians(200)),
]


def refine(img: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """cornerSubPix with a window inside one tag cell: OpenCV's default window reaches into the
    code cells on small tags and biases the corners by up to ~1.5 px (AprilTag's own detector is
    within 0.3 px on the same frames)."""
    c = corners.astype(np.float32).reshape(-1, 1, 2)
    cell = np.linalg.norm(corners - np.roll(corners, 1, axis=0), axis=1).min() / 8
    w = max(1, int(0.45 * cell))
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 0.01)
    return cv2.cornerSubPix(img, c, (w, w), (-1, -1), crit).reshape(4, 2)


def visible(expected: np.ndarray) -> bool:
    return bool(((expected > 5) & (expected < np.array([640 - 6, 480 - 6]))).all())


@pytest.mark.parametrize("pose", POSES)
def test_opencv_tag_corners_within_1px_of_the_pinhole_projection(sim, pose):
    set_pose(sim, *pose)
    img = sim.render()
    found = detect(img)
    p_body, r_body = sim.body_pose()
    checked = seen = 0
    for tag in sim.world.tags:
        expected = sim.cam.project(np.array(tag.corners_world()), r_body, p_body)
        if not visible(expected):
            continue
        assert tag.id in found, f"tag {tag.id} not detected at {pose}"
        seen += 1
        if np.linalg.norm(expected[0] - expected[1]) < 30:
            continue  # a 20-30 px tag: OpenCV's corners scatter by ~1 px whatever the refinement
        err = np.abs(opencv_to_official(refine(img, found[tag.id])) - expected).max()
        assert err < 1.0, f"tag {tag.id} at {pose}: corner error {err:.2f} px"
        checked += 1
    assert seen >= 1 and (checked >= 1 or pose[2] >= 2.0)
    assert set(found) <= {t.id for t in sim.world.tags}  # no false ids


def test_apriltag_library_corners_within_half_a_pixel_everywhere(sim):
    det = _raw_pupil(decimate=1.0)
    checked = 0
    for pose in POSES + [(0.0, 0.0, 2.5, 0.0, 0.0, 0.3)]:
        set_pose(sim, *pose)
        img = sim.render()
        p_body, r_body = sim.body_pose()
        for d in det.detect(img):
            expected = sim.cam.project(np.array(sim.world.tag(d.tag_id).corners_world()), r_body, p_body)
            if not visible(expected):
                continue
            # pupil: counter-clockwise from the print's bottom-left, +0.5 px from OpenCV's pixels
            err = np.abs(d.corners[[3, 2, 1, 0]] - 0.5 - expected).max()
            assert err < 0.5, f"tag {d.tag_id} at {pose}: {err:.2f} px"
            checked += 1
    assert checked >= 15


def test_hidden_tag_and_camera_noise():
    dist = Disturbances(camera_noise_sigma=0.1, hide=(TagHide(0, 0.0, 0.2),))
    with Simulator(world=parse_world(TAGS), disturbances=dist, seed=3,
                   camera=CameraConfig(width=320, height=240)) as s:
        s.reset(0.0, 0.0, 1.0, 0.0)
        f0 = s.frame()
        assert 0 not in detect(f0.pixels)
        while s.episode_time < 0.25:
            f = s.step_to_next_frame()
        assert 0 in detect(f.pixels)
        # noise: about 0.1 * 255 gray levels on the flat ground (top-left corner region)
        patch = f.pixels[:40, :40].astype(float)
        assert 20 < patch.std() < 31
        s.reset(0.0, 0.0, 1.0, 0.0)
        a = s.frame().pixels
        s.reset(0.0, 0.0, 1.0, 0.0)
        b = s.frame().pixels
        assert (a == b).all()  # noise re-seeded per episode: reproducible


def test_frames_imu_and_state_share_the_exact_stamp():
    with Simulator(camera=CameraConfig(width=160, height=120)) as s:
        s.reset(0.0, 0.0, 1.0, 0.0)
        seq0 = s.frame().seq
        f = s.step_to_next_frame()
        assert f.seq == seq0 + 1
        t0 = s.episode_time and s.time - s.episode_time
        assert f.imu.header.stamp == f.state.header.stamp == f.image.header.stamp == t0 + s.frame_period
        assert len(f.imu_samples) >= 3 and len(f.state_samples) >= 1  # >= 100 Hz, >= 50 Hz
        assert all(m.header.stamp < f.stamp for m in f.imu_samples + f.state_samples)
        assert f.imu.linear_acceleration.z == pytest.approx(9.81, abs=0.05)  # hover: specific force = g
        s.reset(0.0, 0.0, 1.0, 0.0)
        g = s.frame()
        assert g.seq == f.seq + 1 and g.stamp > f.stamp  # seqs and time never go back on reset
        # the new episode's first frame is two camera periods after the last: not a regular step
        assert g.stamp - f.stamp == pytest.approx(2 * s.frame_period, abs=1e-9)


def test_imu_rate_zero_keeps_only_the_frames_samples():
    """``imu_rate_hz=0`` (``ibvs sim --imu-rate 0``): no imu between frames, the sample at each
    frame's stamp the same as at 100 Hz, the physics and the state stream untouched."""
    with pytest.raises(ValueError, match="must be >= 0"):
        Simulator(camera=CameraConfig(width=160, height=120), imu_rate_hz=-1.0, render=False)
    runs = []
    for rate in (100.0, 0.0):
        with Simulator(camera=CameraConfig(width=160, height=120), imu_rate_hz=rate, render=False) as s:
            s.reset(0.1, -0.2, 1.0, 0.3)
            cmd = Twist(header=Header(stamp=0.0, seq=0), linear=Vector3(x=0.2, z=0.1))
            frames = [s.step_to_next_frame(cmd) for _ in range(6)]
            runs.append((s, frames))
    (fast, a), (lean, b) = runs
    assert fast.imu_every > 0 and lean.imu_every == 0 and lean.poll_every == fast.poll_every
    assert all(len(f.imu_samples) >= 3 for f in a) and all(not f.imu_samples for f in b)
    for fa, fb in zip(a, b, strict=True):
        assert fb.imu.model_dump(exclude={"header"}) == fa.imu.model_dump(exclude={"header"})
        assert fb.imu.header.stamp == fa.imu.header.stamp == fb.stamp
        assert [m.model_dump() for m in fb.state_samples] == [m.model_dump() for m in fa.state_samples]


def test_large_image_sizes_render():
    with Simulator(camera=CameraConfig(width=1280, height=960)) as s:
        img = s.render()
        assert img.shape == (960, 1280)
        assert s.camera_info().fx == pytest.approx(640 / math.tan(math.radians(50)))
