"""The ``ibvs tags --snapshot`` picture: detections drawn on the frame."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from schemas import TagDetection
from services.detector.conventions import as_gray, corners_array


def draw_detections(gray: np.ndarray, detections: Sequence[TagDetection]) -> np.ndarray:
    """BGR copy of ``gray`` with each tag outlined (green), its top edge marked (red), its
    top-left corner dotted and its id written at the centre."""
    img = cv2.cvtColor(as_gray(gray), cv2.COLOR_GRAY2BGR)
    scale = max(1.0, min(img.shape[:2]) / 480.0)
    thick = max(1, round(2 * scale))
    for d in detections:
        c = corners_array(d)
        pts = np.round(c).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], True, (0, 200, 0), thick, cv2.LINE_AA)
        cv2.line(img, tuple(pts[0, 0]), tuple(pts[1, 0]), (0, 0, 255), thick, cv2.LINE_AA)
        cv2.circle(img, tuple(pts[0, 0]), thick + 2, (0, 0, 255), -1, cv2.LINE_AA)
        label = str(d.id)
        fs = 0.6 * scale
        (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, fs, thick)
        org = (int(round(d.center.u - tw / 2)), int(round(d.center.v + th / 2)))
        cv2.putText(img, label, org, cv2.FONT_HERSHEY_SIMPLEX, fs, (255, 255, 255), thick + 2, cv2.LINE_AA)
        cv2.putText(img, label, org, cv2.FONT_HERSHEY_SIMPLEX, fs, (255, 0, 0), thick, cv2.LINE_AA)
    return img
