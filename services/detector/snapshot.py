"""The picture ``ibvs tags --snapshot`` writes: each tag outlined, its id readable at a glance.

The id is written OUTSIDE the tag (above its outline, below when there is no room), large, white
on a black box with a green border: over the tag's own black-and-white cells a label is lost.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from schemas import TagDetection
from services.detector.detect import as_gray, corners_array

GREEN = (0, 200, 0)  # BGR
RED = (0, 0, 255)
WHITE = (255, 255, 255)
BLACK = (0, 0, 0)


def label_box(bbox: tuple[int, int, int, int], text_wh: tuple[int, int], image_wh: tuple[int, int],
              pad: int) -> tuple[int, int, int, int]:
    """Where the label goes: centred above the tag's bounding box ``(x0, y0, x1, y1)``, below
    it when the top is too close to the image edge; kept inside the image. Returns the box."""
    x0, y0, x1, y1 = bbox
    tw, th = text_wh
    w, h = tw + 2 * pad, th + 2 * pad
    left = int(round((x0 + x1) / 2 - w / 2))
    top = y0 - pad - h
    if top < 0:
        top = y1 + pad
    left = min(max(0, left), max(0, image_wh[0] - w))
    top = min(max(0, top), max(0, image_wh[1] - h))
    return left, top, left + w, top + h


def draw_snapshot(gray: np.ndarray, detections: Sequence[TagDetection]) -> np.ndarray:
    """BGR copy of ``gray``: each tag outlined (green), its top edge red, its top-left corner
    dotted, its id in a contrasting box outside the tag."""
    img = cv2.cvtColor(as_gray(gray), cv2.COLOR_GRAY2BGR)
    H, W = img.shape[:2]
    scale = max(1.0, min(H, W) / 480.0)
    thick = max(1, round(2 * scale))
    font, fs, ft = cv2.FONT_HERSHEY_SIMPLEX, 0.9 * scale, max(2, round(2 * scale))
    pad = max(3, round(4 * scale))
    for d in detections:
        c = corners_array(d)
        pts = np.round(c).astype(np.int32).reshape(-1, 1, 2)
        cv2.polylines(img, [pts], True, GREEN, thick, cv2.LINE_AA)
        cv2.line(img, tuple(pts[0, 0]), tuple(pts[1, 0]), RED, thick, cv2.LINE_AA)
        cv2.circle(img, tuple(pts[0, 0]), thick + 2, RED, -1, cv2.LINE_AA)
        label = f"id {d.id}"
        (tw, th), base = cv2.getTextSize(label, font, fs, ft)
        x0, y0 = (int(v) for v in c.min(axis=0))
        x1, y1 = (int(v) for v in c.max(axis=0))
        bx0, by0, bx1, by1 = label_box((x0, y0, x1, y1), (tw, th + base), (W, H), pad)
        cv2.rectangle(img, (bx0, by0), (bx1, by1), BLACK, -1)
        cv2.rectangle(img, (bx0, by0), (bx1, by1), GREEN, max(1, thick // 2))
        cv2.putText(img, label, (bx0 + pad, by1 - pad - base), font, fs, WHITE, ft, cv2.LINE_AA)
    return img
