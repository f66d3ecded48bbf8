"""Files the camera tests share: one rendered flight (the simulator, in-process) as an MJPG video,
its ROS calibration, and a folder of its frames; made once per session."""

from __future__ import annotations

from pathlib import Path

import cv2
import pytest
from camera_testing import render_flight, write_ros_calibration, write_video


@pytest.fixture(scope="session")
def flight(tmp_path_factory) -> dict:
    try:
        frames, info = render_flight()
    except Exception as exc:  # no EGL/OSMesa here
        pytest.skip(f"simulator unavailable: {exc!r}")
    d = tmp_path_factory.mktemp("flight")
    folder = d / "frames"
    folder.mkdir()
    for i, f in enumerate(frames):
        cv2.imwrite(str(folder / f"frame_{i:04d}.png"), f)
    return {"frames": frames, "info": info, "video": write_video(d / "flight.avi", frames),
            "calibration": write_ros_calibration(d / "camera.yaml", info), "folder": folder, "dir": d}


@pytest.fixture
def video(flight) -> Path:
    return flight["video"]


@pytest.fixture
def calibration(flight) -> Path:
    return flight["calibration"]
