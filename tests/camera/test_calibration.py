"""Calibration files in the formats users have -> CameraInfo (services/camera/calibration.py)."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from services.camera.calibration import (
    DEFAULT_MOUNT,
    CalibrationError,
    camera_info,
    load_calibration,
    mount_pose,
    parse_mount,
)
from services.common.geometry import quat_to_matrix

# What ROS' camera_calibration writes (ost.yaml), numbers of a real 640x480 webcam calibration
ROS_OST = """\
image_width: 640
image_height: 480
camera_name: narrow_stereo
camera_matrix:
  rows: 3
  cols: 3
  data: [612.1, 0.0, 321.7, 0.0, 611.4, 238.2, 0.0, 0.0, 1.0]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.1123, -0.2345, 0.0011, -0.0007, 0.0]
rectification_matrix:
  rows: 3
  cols: 3
  data: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
projection_matrix:
  rows: 3
  cols: 4
  data: [620.3, 0.0, 322.0, 0.0, 0.0, 619.8, 237.9, 0.0, 0.0, 0.0, 1.0, 0.0]
"""


def _opencv_file(path, *, width=640, dist=(0.1123, -0.2345, 0.0011, -0.0007, 0.0), mount=None):
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", width)
    fs.write("image_height", 480)
    fs.write("camera_matrix", np.array([[612.1, 0, 321.7], [0, 611.4, 238.2], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.array([dist]))
    if mount is not None:
        fs.startWriteStruct("mount", cv2.FileNode_MAP)
        for name, vals in mount.items():
            fs.startWriteStruct(name, cv2.FileNode_SEQ)
            for v in vals:
                fs.write("", float(v))
            fs.endWriteStruct()
        fs.endWriteStruct()
    fs.release()
    return path


def _same_intrinsics(cal) -> None:
    assert (cal.width, cal.height) == (640, 480)
    assert (cal.fx, cal.fy, cal.cx, cal.cy) == (612.1, 611.4, 321.7, 238.2)
    assert cal.distortion_model == "plumb_bob"
    assert cal.distortion == pytest.approx((0.1123, -0.2345, 0.0011, -0.0007, 0.0))


def test_ros_camera_info_yaml(tmp_path) -> None:
    p = tmp_path / "ost.yaml"
    p.write_text(ROS_OST)
    cal = load_calibration(p)
    _same_intrinsics(cal)
    info = camera_info(cal, rate_hz=25.0)
    assert (info.fx, info.cy, info.rate_hz) == (612.1, 238.2, 25.0)
    assert info.distortion == list(cal.distortion) and info.mount == DEFAULT_MOUNT


@pytest.mark.parametrize("suffix", [".yml", ".xml"])
def test_opencv_filestorage_yaml_and_xml(tmp_path, suffix) -> None:
    cal = load_calibration(_opencv_file(tmp_path / f"calib{suffix}"))
    _same_intrinsics(cal)
    assert cal.mount is None


def test_mount_from_either_file_and_the_flag(tmp_path) -> None:
    p = tmp_path / "ost.yaml"
    p.write_text(ROS_OST + "mount:\n  xyz: [0.1, 0.0, -0.05]\n  rpy_deg: [180.0, 0.0, 0.0]\n")
    ros = load_calibration(p)
    cv = load_calibration(_opencv_file(tmp_path / "c.yml", mount={"xyz": [0.1, 0, -0.05],
                                                                   "rpy_deg": [180, 0, 0]}))
    assert ros.mount == cv.mount
    assert ros.mount.position.x == 0.1 and ros.mount.position.z == -0.05
    R = quat_to_matrix(*ros.mount.orientation.as_list())  # roll 180: optical z (forward) = body -z (down)
    assert np.allclose(np.array(R) @ [0, 0, 1], [0, 0, -1])
    flag = parse_mount("0,0,-0.035,180,0,-90")
    assert camera_info(ros, mount=flag).mount == flag  # the flag over the file
    assert camera_info(ros).mount == ros.mount  # the file over the default


def test_default_mount_is_the_sims(flight) -> None:
    sim = flight["info"].mount
    assert np.allclose(DEFAULT_MOUNT.position.as_list(), sim.position.as_list())
    assert np.allclose(quat_to_matrix(*DEFAULT_MOUNT.orientation.as_list()),
                       quat_to_matrix(*sim.orientation.as_list()), atol=1e-12)


def test_mount_rpy_convention() -> None:
    R = np.array(quat_to_matrix(*mount_pose((0, 0, 0), (0, 0, 90)).orientation.as_list()))
    assert np.allclose(R @ [1, 0, 0], [0, 1, 0])  # yaw 90: x -> y
    R = np.array(quat_to_matrix(*mount_pose((0, 0, 0), (10, 20, 30)).orientation.as_list()))
    r, p, y = map(math.radians, (10, 20, 30))
    Rx = np.array([[1, 0, 0], [0, math.cos(r), -math.sin(r)], [0, math.sin(r), math.cos(r)]])
    Ry = np.array([[math.cos(p), 0, math.sin(p)], [0, 1, 0], [-math.sin(p), 0, math.cos(p)]])
    Rz = np.array([[math.cos(y), -math.sin(y), 0], [math.sin(y), math.cos(y), 0], [0, 0, 1]])
    assert np.allclose(R, Rz @ Ry @ Rx)
    with pytest.raises(ValueError, match="6 comma-separated"):
        parse_mount("1,2,3")


def test_wrong_size_names_both_sizes(tmp_path) -> None:
    cal = load_calibration(_opencv_file(tmp_path / "c.yml", width=800))
    why = cal.size_error(640, 480)
    assert why is not None and "800x480" in why and "640x480" in why and "c.yml" in why
    assert cal.size_error(800, 480) is None


def test_missing_file_says_how_to_calibrate(tmp_path) -> None:
    with pytest.raises(CalibrationError, match="camera_calibration.*calibrateCamera"):
        load_calibration(tmp_path / "none.yaml")


@pytest.mark.parametrize("edit, match", [
    (lambda t: t.replace("0.0, 0.0, 1.0]\ndistortion_model", "0.0, 0.0, 2.0]\ndistortion_model"),
     r"\[fx 0 cx; 0 fy cy; 0 0 1\]"),
    (lambda t: t.replace("data: [612.1, 0.0,", "data: [612.1, 3.0,"), "skew"),
    (lambda t: t.replace("cols: 5\n  data: [0.1123, -0.2345, 0.0011, -0.0007, 0.0]",
                         "cols: 3\n  data: [0.1, 0.2, 0.3]"), "takes 4 or 5 coefficients, got 3"),
    (lambda t: t.replace("plumb_bob", "fancy_lens"), "fancy_lens"),
    (lambda t: t.replace("image_width: 640", "image_width: -1"), "positive integers"),
    (lambda t: t.replace("image_height: 480\n", ""), "missing image_height"),
    (lambda t: "just: text\n", "not a ROS camera_info YAML"),
    (lambda t: t + "mount: {xyz: [1, 2]}\n", "mount"),
])
def test_bad_files_name_the_field(tmp_path, edit, match) -> None:
    p = tmp_path / "bad.yaml"
    p.write_text(edit(ROS_OST))
    with pytest.raises(CalibrationError, match=match) as err:
        load_calibration(p)
    assert "bad.yaml" in str(err.value)


def test_non_plumb_bob_models(tmp_path) -> None:
    """8 coefficients are the rational polynomial; an equidistant lens says so; both reach the
    wire's CameraInfo with their model."""
    p = tmp_path / "fish.yaml"
    p.write_text(ROS_OST.replace("plumb_bob", "equidistant").replace(
        "cols: 5\n  data: [0.1123, -0.2345, 0.0011, -0.0007, 0.0]", "cols: 4\n  data: [0.1, 0.01, 0.0, 0.0]"))
    cal = load_calibration(p)
    assert cal.distortion_model == "equidistant" and len(cal.distortion) == 4
    cal8 = load_calibration(_opencv_file(tmp_path / "r.yml", dist=(0.1, 0.01, 0, 0, 0.001, 0.2, 0.01, 0.001)))
    assert cal8.distortion_model == "rational_polynomial"
    assert camera_info(cal).distortion_model == "equidistant"
    info8 = camera_info(cal8)
    assert info8.distortion_model == "rational_polynomial" and len(info8.distortion) == 8
