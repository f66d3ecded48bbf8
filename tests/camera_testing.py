"""Real files for the camera driver's tests: videos written with OpenCV from frames the simulator
renders in-process (a pass over the thesis' tag), and the matching calibration files."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np

from services.camera.calibration import from_camera_info, ros_yaml

# a slow pass over tag 0 at 0.9..1.3 m, turning: the tag stays in view in every frame
FLIGHT_FRAMES = 48


def flight_poses(n: int = FLIGHT_FRAMES) -> list[tuple[float, float, float, float]]:
    return [(0.15 * math.sin(2 * math.pi * i / n), 0.1 * math.cos(2 * math.pi * i / n),
             1.1 + 0.2 * math.sin(math.pi * i / n), 0.3 * math.sin(2 * math.pi * i / n)) for i in range(n)]


def render_flight(n: int = FLIGHT_FRAMES):
    """(frames as mono8 arrays, the sim's CameraInfo)."""
    from services.sim.simulator import Simulator

    with Simulator() as sim:
        frames = []
        for pose in flight_poses(n):
            sim.reset(*pose)
            img = sim.render()
            frames.append(cv2.cvtColor(img, cv2.COLOR_RGB2GRAY) if img.ndim == 3 else img)
        return frames, sim.camera_info()


def write_video(path: Path, frames: list[np.ndarray], fps: float = 30.0, fourcc: str = "MJPG") -> Path:
    h, w = frames[0].shape[:2]
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), fps, (w, h), isColor=True)
    assert out.isOpened(), f"OpenCV cannot write {path} with {fourcc}"
    for f in frames:
        out.write(cv2.cvtColor(f, cv2.COLOR_GRAY2BGR) if f.ndim == 2 else f)
    out.release()
    return path


def write_ros_calibration(path: Path, info) -> Path:
    path.write_text(ros_yaml(from_camera_info(info)))
    return path


def write_opencv_calibration(path: Path, info, *, width: int | None = None) -> Path:
    """An OpenCV FileStorage file (YAML or XML by suffix) as calibrateCamera scripts write it."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", int(width or info.width))
    fs.write("image_height", int(info.height))
    fs.write("camera_matrix", np.array([[info.fx, 0, info.cx], [0, info.fy, info.cy], [0, 0, 1]], float))
    fs.write("distortion_coefficients", np.array([info.distortion], float))
    fs.release()
    return path
