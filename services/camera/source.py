"""Where frames come from: a V4L2 device, a video file, a network stream or a folder of images.

:func:`classify` turns the user's ``--source`` into a :class:`Source`; :func:`open_reader` opens it
(OpenCV's ``VideoCapture`` for the first three, :class:`FolderReader` for a folder); every reader
gives frames as OpenCV arrays, :func:`to_mono8` makes them what the detector takes (schemas
``Image`` is mono8 only). Pure of the bus: the capture thread (:mod:`.capture`) drives them.
"""

from __future__ import annotations

import logging
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, Protocol

import cv2
import numpy as np

log = logging.getLogger("ibvs.camera")

Kind = Literal["device", "file", "stream", "folder"]
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp")
FOLDER_RATE_HZ = 10.0  # a folder has no frame rate of its own: this one unless --rate says


class SourceError(RuntimeError):
    """A source that cannot be used at all (no such file, not a video): reopening will not help."""


@dataclass(frozen=True)
class Source:
    kind: Kind
    target: str | int  # device index or path, file path, URL, folder
    text: str  # as the user wrote it

    @property
    def live(self) -> bool:
        """Devices and streams deliver frames as they come (and may come back after a loss);
        files and folders are read at a pace and end."""
        return self.kind in ("device", "stream")


def classify(text: str) -> Source:
    """``0`` / ``/dev/video0`` -> device, ``rtsp://`` / ``http(s)://`` ... -> stream, a folder ->
    folder, anything else -> a video file (which must exist)."""
    t = text.strip()
    if re.fullmatch(r"\d+", t):
        return Source("device", int(t), text)
    if t.startswith("/dev/"):
        return Source("device", t, text)
    if re.match(r"^[a-zA-Z][a-zA-Z0-9+.-]*://", t):
        return Source("stream", t, text)
    p = Path(t)
    if p.is_dir():
        return Source("folder", str(p), text)
    if not p.exists():
        raise SourceError(f"--source {text}: no such file or folder (a device is /dev/videoN or its "
                          f"index N, a stream an rtsp:// or http:// URL)")
    return Source("file", str(p), text)


class Reader(Protocol):
    fps: float | None  # the source's own rate, Hz (None: unknown / not given)

    def read(self) -> np.ndarray | None:
        """The next frame, None at the end (file) or on a failed read (device, stream)."""

    def close(self) -> None: ...


class CaptureReader:
    """OpenCV ``VideoCapture`` on a device, a file or a stream."""

    def __init__(self, source: Source, *, request_fps: float | None = None) -> None:
        self.source = source
        if source.kind == "device":
            # V4L2 for devices; a buffer of 1 keeps OpenCV from handing out stale frames
            self.cap = cv2.VideoCapture(source.target, cv2.CAP_V4L2)
        elif source.kind == "stream":
            self.cap = cv2.VideoCapture(str(source.target), cv2.CAP_FFMPEG)
        else:
            self.cap = cv2.VideoCapture(str(source.target))
        if not self.cap.isOpened():
            self.cap.release()
            raise OSError(f"OpenCV cannot open {source.text}")
        if source.live:
            self.cap.set(cv2.CAP_PROP_BUFFERSIZE, 1)
            if request_fps:
                self.cap.set(cv2.CAP_PROP_FPS, float(request_fps))
        fps = float(self.cap.get(cv2.CAP_PROP_FPS) or 0.0)
        self.fps = fps if math.isfinite(fps) and 0.0 < fps < 1000.0 else None

    def read(self) -> np.ndarray | None:
        ok, frame = self.cap.read()
        return frame if ok and frame is not None and frame.size else None

    def close(self) -> None:
        self.cap.release()


class FolderReader:
    """The images of a folder in name order (``IMAGE_SUFFIXES``), each read once per pass; an
    image OpenCV cannot read is skipped and counted in :attr:`unreadable`."""

    fps = None

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)
        self.paths = sorted(p for p in self.folder.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not self.paths:
            raise SourceError(f"--source {folder}: no images ({', '.join(IMAGE_SUFFIXES)}) in this folder")
        self.index = 0
        self.unreadable = 0

    def read(self) -> np.ndarray | None:
        while self.index < len(self.paths):
            p = self.paths[self.index]
            self.index += 1
            img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            if img is not None and img.size:
                return img
            self.unreadable += 1
            log.warning("%s: not an image OpenCV can read: skipped", p)
        return None

    def close(self) -> None:
        pass


def open_reader(source: Source, *, request_fps: float | None = None) -> Reader:
    """Open ``source``. :class:`OSError` when it is not there now (a device unplugged, a stream
    down: try again later); :class:`SourceError` when it never will be (a corrupt file)."""
    if source.kind == "folder":
        return FolderReader(source.target)  # type: ignore[arg-type]
    try:
        return CaptureReader(source, request_fps=request_fps)
    except OSError:
        if source.kind == "file":
            raise SourceError(f"{source.text}: OpenCV finds no video stream in this file (corrupt, or "
                              f"not a video format its FFmpeg reads)") from None
        raise


def to_mono8(frame: np.ndarray) -> np.ndarray:
    """A frame as a C-contiguous (height, width) uint8 array: colour (OpenCV's BGR / BGRA) to
    luma with ``cv2.cvtColor``, 16-bit to its high byte."""
    if frame.dtype == np.uint16:
        frame = (frame >> 8).astype(np.uint8)
    elif frame.dtype != np.uint8:
        raise ValueError(f"frame dtype {frame.dtype} is not 8- or 16-bit")
    if frame.ndim == 3:
        if frame.shape[2] == 1:
            frame = frame[:, :, 0]
        elif frame.shape[2] == 3:
            frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY)
        elif frame.shape[2] == 4:
            frame = cv2.cvtColor(frame, cv2.COLOR_BGRA2GRAY)
        else:
            raise ValueError(f"frame with {frame.shape[2]} channels")
    elif frame.ndim != 2:
        raise ValueError(f"frame of shape {frame.shape}")
    return np.ascontiguousarray(frame)
