"""Camera calibration files -> :class:`schemas.CameraInfo`: the formats users have, pure functions.

- ROS ``camera_info`` YAML, what ``camera_calibration`` (``cameracalibrator.py``) and
  ``camera_info_manager`` write: ``image_width``, ``image_height``, ``camera_matrix`` /
  ``distortion_coefficients`` / ``rectification_matrix`` / ``projection_matrix`` as
  ``{rows, cols, data}``, ``distortion_model`` (``plumb_bob``, ``rational_polynomial``,
  ``equidistant``). The driver publishes RAW images, so ``camera_matrix`` (K) and the distortion
  are what describe them; R and P (the rectified view) are read for their shape only.
- OpenCV ``cv2.FileStorage`` YAML or XML, what OpenCV's calibration sample and most
  ``calibrateCamera`` scripts write: ``camera_matrix`` (or ``cameraMatrix`` / ``K``) and
  ``distortion_coefficients`` (or ``distCoeffs`` / ``dist_coeffs`` / ``D``) as ``opencv-matrix``,
  ``image_width`` / ``image_height``; an optional ``distortion_model`` string, else the model is
  inferred from the coefficient count (4 or 5: ``plumb_bob``, 8: ``rational_polynomial``; a
  fisheye file must say ``equidistant``, its 4 coefficients look like plumb-bob's).

Both may carry the camera mount on the body, a section this project defines (docs/camera.md)::

    mount:
      xyz: [0.0, 0.0, -0.035]      # m: the optical centre in the body frame (FLU)
      rpy_deg: [180.0, 0.0, -90.0] # deg: roll, pitch, yaw of the optical frame in the body frame

``rpy_deg`` is the fixed-axis roll-pitch-yaw of ROS' URDF (R = Rz(yaw) Ry(pitch) Rx(roll)),
rotating optical-frame coordinates into the body frame. Without it (and without ``--mount``) the
mount is :data:`DEFAULT_MOUNT_XYZ` / :data:`DEFAULT_MOUNT_RPY_DEG`: the simulator's downward camera
(3.5 cm below the body centre, looking down, image top toward body +x).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from schemas import CameraInfo, Header, Pose, Quaternion, Vector3
from schemas.messages import DISTORTION_COEFFS
from services.common.geometry import matrix_to_quat

# The sim's camera mount (services/sim: its compiled model; measured there): looking down, image
# top toward body +x, optical centre 3.5 cm below the body centre.
DEFAULT_MOUNT_XYZ = (0.0, 0.0, -0.035)
DEFAULT_MOUNT_RPY_DEG = (180.0, 0.0, -90.0)

# Coefficients per model, in ROS' and OpenCV's order: the wire's (schemas.messages)
MODEL_COEFFS = DISTORTION_COEFFS

HOW_TO_CALIBRATE = (
    "calibrate the camera first: with ROS, `ros2 run camera_calibration cameracalibrator --size 8x6 "
    "--square 0.025 image:=/camera/image_raw` (it writes ost.yaml, a camera_info YAML); with OpenCV, "
    "cv2.calibrateCamera on views of a chessboard, saved with cv2.FileStorage (camera_matrix, "
    "distortion_coefficients, image_width, image_height); then pass --calibration FILE "
    "(docs/camera.md)")


class CalibrationError(ValueError):
    """A calibration file that cannot describe the camera; the message names the file and the field."""


@dataclass(frozen=True)
class Calibration:
    """Intrinsics of the raw image (pixels, OpenCV pixel-centre convention) and, when the file
    has one, the mount."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    distortion_model: str = "plumb_bob"
    distortion: tuple[float, ...] = ()
    mount: Pose | None = None  # from the file's ``mount`` section
    path: Path | None = None

    def size_error(self, width: int, height: int) -> str | None:
        """Why a stream of ``width`` x ``height`` px does not fit this calibration, or None."""
        if (width, height) == (self.width, self.height):
            return None
        where = f" ({self.path})" if self.path else ""
        return (f"the calibration{where} is for {self.width}x{self.height} px but the stream is "
                f"{width}x{height} px: calibrate at the stream's size, or set the camera to "
                f"{self.width}x{self.height}")


# -- the mount ------------------------------------------------------------------------------------


def mount_pose(xyz: Sequence[float], rpy_deg: Sequence[float]) -> Pose:
    """Pose of the optical frame in the body frame from a position (m) and fixed-axis roll,
    pitch, yaw (deg, R = Rz(yaw) Ry(pitch) Rx(roll))."""
    vals = [*xyz, *rpy_deg]
    if len(xyz) != 3 or len(rpy_deg) != 3 or not all(math.isfinite(float(v)) for v in vals):
        raise ValueError(f"mount: expected 3 finite numbers for xyz and 3 for rpy_deg, got {xyz!r}, "
                         f"{rpy_deg!r}")
    r, p, y = (math.radians(float(a)) for a in rpy_deg)
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    R = ((cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr),
         (sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr),
         (-sp, cp * sr, cp * cr))
    qx, qy, qz, qw = matrix_to_quat(R)
    return Pose(position=Vector3(x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2])),
                orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))


DEFAULT_MOUNT = mount_pose(DEFAULT_MOUNT_XYZ, DEFAULT_MOUNT_RPY_DEG)


def parse_mount(text: str) -> Pose:
    """``X,Y,Z,ROLL,PITCH,YAW_DEG`` (m, deg) -> the mount pose."""
    try:
        vals = [float(p) for p in text.split(",")]
    except ValueError:
        raise ValueError(f"--mount: expected X,Y,Z,ROLL,PITCH,YAW_DEG (m, deg), got {text!r}") from None
    if len(vals) != 6:
        raise ValueError(f"--mount: expected 6 comma-separated numbers X,Y,Z,ROLL,PITCH,YAW_DEG, "
                         f"got {text!r}")
    return mount_pose(vals[:3], vals[3:])


# -- files ----------------------------------------------------------------------------------------


def load_calibration(path: str | Path) -> Calibration:
    """Read a ROS camera_info YAML or an OpenCV FileStorage YAML/XML; :class:`CalibrationError`
    naming the file and what is wrong with it."""
    p = Path(path)
    try:
        text = p.read_text(errors="replace")
    except FileNotFoundError:
        raise CalibrationError(f"calibration file {p} does not exist; {HOW_TO_CALIBRATE}") from None
    except OSError as exc:
        raise CalibrationError(f"cannot read calibration file {p}: {exc.strerror or exc}") from None
    try:
        if is_opencv_storage(p, text):
            cal = parse_opencv_storage(p)
        else:
            cal = parse_ros_yaml(text)
    except CalibrationError as exc:
        raise CalibrationError(f"{p}: {exc}") from None
    return replace(cal, path=p)


def is_opencv_storage(path: Path, text: str) -> bool:
    """OpenCV's FileStorage (XML, or YAML with its ``%YAML:1.0`` directive / ``opencv-matrix``
    tags, which a plain YAML parser refuses) rather than ROS' plain YAML."""
    head = text.lstrip()[:200]
    return (path.suffix.lower() == ".xml" or head.startswith("<?xml") or head.startswith("%YAML:")
            or "opencv-matrix" in text)


def parse_ros_yaml(text: str) -> Calibration:
    """A ROS camera_info YAML's text -> :class:`Calibration`."""
    import yaml

    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise CalibrationError(f"not YAML: {exc}") from None
    if not isinstance(doc, dict):
        raise CalibrationError("expected a ROS camera_info YAML mapping (image_width, camera_matrix, ...)")
    missing = [k for k in ("image_width", "image_height", "camera_matrix") if k not in doc]
    if missing:
        raise CalibrationError(f"missing {', '.join(missing)}: not a ROS camera_info YAML "
                               f"(nor an OpenCV FileStorage file)")
    k = _ros_matrix(doc, "camera_matrix", (3, 3))
    dist: list[float] = []
    if doc.get("distortion_coefficients") is not None:
        dist = _ros_matrix(doc, "distortion_coefficients", None)
    for name, shape in (("rectification_matrix", (3, 3)), ("projection_matrix", (3, 4))):
        if doc.get(name) is not None:
            _ros_matrix(doc, name, shape)  # checked, not used: the images are raw
    model = doc.get("distortion_model") or _model_for(len(dist))
    return _calibration(doc["image_width"], doc["image_height"], k, str(model), dist,
                        _mount_from(doc.get("mount")))


def _ros_matrix(doc: dict, name: str, shape: tuple[int, int] | None) -> list[float]:
    m = doc[name]
    if not isinstance(m, dict) or "data" not in m:
        raise CalibrationError(f"{name}: expected {{rows, cols, data}}, got {m!r:.80}")
    data = m["data"]
    if not isinstance(data, list) or not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                             for v in data):
        raise CalibrationError(f"{name}.data: expected a list of numbers, got {data!r:.80}")
    rows, cols = m.get("rows"), m.get("cols")
    if rows is not None and cols is not None and rows * cols != len(data):
        raise CalibrationError(f"{name}: rows x cols = {rows}x{cols} but data has {len(data)} numbers")
    if shape is not None and (len(data) != shape[0] * shape[1] or (rows, cols) not in ((None, None), shape)):
        raise CalibrationError(f"{name}: expected {shape[0]}x{shape[1]}, got {rows}x{cols} "
                               f"({len(data)} numbers)")
    return [float(v) for v in data]


def parse_opencv_storage(path: Path) -> Calibration:
    """An OpenCV FileStorage YAML/XML file -> :class:`Calibration` (cv2.FileStorage reads it)."""
    import cv2

    try:
        fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as exc:
        raise CalibrationError(f"OpenCV cannot parse it as FileStorage: {str(exc).strip()[:200]}") from None
    try:
        if not fs.isOpened():
            raise CalibrationError("OpenCV cannot open it as FileStorage")
        k = _fs_matrix(fs, ("camera_matrix", "cameraMatrix", "K"), required=True)
        dist = _fs_matrix(fs, ("distortion_coefficients", "distCoeffs", "dist_coeffs", "D"), required=False)
        width, height = _fs_int(fs, "image_width"), _fs_int(fs, "image_height")
        model_node = fs.getNode("distortion_model")
        model = model_node.string() if not model_node.empty() else _model_for(len(dist))
        mount = _fs_mount(fs.getNode("mount"))
    finally:
        fs.release()
    if len(k) != 9:
        raise CalibrationError(f"camera_matrix: expected 3x3, got {len(k)} numbers")
    return _calibration(width, height, k, model, dist, mount)


def _fs_matrix(fs, names: Sequence[str], *, required: bool) -> list[float]:
    for name in names:
        node = fs.getNode(name)
        if node.empty():
            continue
        if node.isSeq():
            return [float(node.at(i).real()) for i in range(node.size())]
        mat = node.mat()
        if mat is None:
            raise CalibrationError(f"{name}: not an opencv-matrix")
        return [float(v) for v in mat.reshape(-1)]
    if required:
        raise CalibrationError(f"no {' / '.join(names)}: not an OpenCV calibration")
    return []


def _fs_int(fs, name: str) -> int:
    node = fs.getNode(name)
    if node.empty():
        raise CalibrationError(f"missing {name}: the image size the calibration was made at")
    v = node.real()
    if v != int(v):
        raise CalibrationError(f"{name}: expected an integer, got {v}")
    return int(v)


def _fs_mount(node) -> Pose | None:
    if node.empty():
        return None

    def seq(name: str) -> list[float]:
        n = node.getNode(name)
        if n.empty() or not n.isSeq():
            raise CalibrationError(f"mount.{name}: expected a sequence of 3 numbers")
        return [float(n.at(i).real()) for i in range(n.size())]

    try:
        return mount_pose(seq("xyz"), seq("rpy_deg"))
    except ValueError as exc:
        raise CalibrationError(str(exc)) from None


def _mount_from(section: object) -> Pose | None:
    if section is None:
        return None
    if not isinstance(section, dict) or set(section) - {"xyz", "rpy_deg"} or len(section) != 2:
        raise CalibrationError(f"mount: expected {{xyz: [X, Y, Z], rpy_deg: [ROLL, PITCH, YAW]}}, got "
                               f"{section!r:.80}")
    try:
        return mount_pose(section["xyz"], section["rpy_deg"])
    except (TypeError, ValueError) as exc:
        raise CalibrationError(str(exc)) from None


def _model_for(n: int) -> str:
    return "rational_polynomial" if n == 8 else "plumb_bob"


def _calibration(width: object, height: object, k: Sequence[float], model: str, dist: Sequence[float],
                 mount: Pose | None) -> Calibration:
    if not isinstance(width, int) or not isinstance(height, int) or isinstance(width, bool) \
            or width <= 0 or height <= 0:
        raise CalibrationError(f"image_width / image_height: expected positive integers, got {width!r} x "
                               f"{height!r}")
    fx, skew, cx, zero1, fy, cy, z0, z1, one = k
    if not all(math.isfinite(v) for v in k) or fx <= 0 or fy <= 0:
        raise CalibrationError(f"camera_matrix: fx and fy must be > 0 and all entries finite, got {list(k)}")
    if (zero1, z0, z1, one) != (0.0, 0.0, 0.0, 1.0):
        raise CalibrationError(f"camera_matrix: expected [fx 0 cx; 0 fy cy; 0 0 1], got {list(k)}")
    if abs(skew) > 1e-6 * fx:
        raise CalibrationError(f"camera_matrix: skew {skew} is not supported (CameraInfo has none); "
                               "calibrate without a skew term (OpenCV's default)")
    if model not in MODEL_COEFFS:
        raise CalibrationError(f"distortion_model {model!r}: expected one of {', '.join(MODEL_COEFFS)}")
    if not all(math.isfinite(v) for v in dist):
        raise CalibrationError(f"distortion_coefficients: not all finite: {list(dist)}")
    if dist and len(dist) not in MODEL_COEFFS[model]:
        raise CalibrationError(f"distortion_model {model} takes {' or '.join(map(str, MODEL_COEFFS[model]))} "
                               f"coefficients, got {len(dist)}")
    return Calibration(width=width, height=height, fx=float(fx), fy=float(fy), cx=float(cx), cy=float(cy),
                       distortion_model=model, distortion=tuple(float(v) for v in dist), mount=mount)


# -- to the wire ----------------------------------------------------------------------------------


def camera_info(cal: Calibration, *, mount: Pose | None = None, rate_hz: float = 30.0,
                stamp: float = 0.0) -> CameraInfo:
    """The wire's CameraInfo: ``mount`` (a ``--mount`` flag) over the file's over the default; the
    lens model and its coefficients as the file names them (the controller undistorts with them)."""
    return CameraInfo(header=Header(stamp=stamp, seq=0, frame_id="camera_optical"), width=cal.width,
                      height=cal.height, fx=cal.fx, fy=cal.fy, cx=cal.cx, cy=cal.cy,
                      distortion_model=cal.distortion_model,  # type: ignore[arg-type]
                      distortion=list(cal.distortion), mount=mount or cal.mount or DEFAULT_MOUNT,
                      rate_hz=rate_hz)


def ros_yaml(cal: Calibration, name: str = "camera") -> str:
    """``cal`` as a ROS camera_info YAML (what camera_calibration writes; P = [K | 0], R = I)."""
    k = [cal.fx, 0.0, cal.cx, 0.0, cal.fy, cal.cy, 0.0, 0.0, 1.0]
    p = [cal.fx, 0.0, cal.cx, 0.0, 0.0, cal.fy, cal.cy, 0.0, 0.0, 0.0, 1.0, 0.0]
    d = list(cal.distortion)

    def mat(rows: int, cols: int, data: list[float]) -> str:
        return f"\n  rows: {rows}\n  cols: {cols}\n  data: [{', '.join(repr(float(v)) for v in data)}]"

    return (f"image_width: {cal.width}\nimage_height: {cal.height}\ncamera_name: {name}\n"
            f"camera_matrix:{mat(3, 3, k)}\ndistortion_model: {cal.distortion_model}\n"
            f"distortion_coefficients:{mat(1, len(d), d)}\n"
            f"rectification_matrix:{mat(3, 3, [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0])}\n"
            f"projection_matrix:{mat(3, 4, p)}\n")


def from_camera_info(info: CameraInfo) -> Calibration:
    """A CameraInfo's intrinsics (e.g. the sim's, or a recording's) as a :class:`Calibration`."""
    return Calibration(width=info.width, height=info.height, fx=info.fx, fy=info.fy, cx=info.cx, cy=info.cy,
                       distortion_model=info.distortion_model,
                       distortion=tuple(info.distortion), mount=info.mount)
