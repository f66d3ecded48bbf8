"""Corner order, pixel convention and the small helpers every detector backend shares.

Corner convention (the one on the wire, see :class:`schemas.TagDetection`)
-------------------------------------------------------------------------
Pixels are in OpenCV's pixel-centre convention (the centre of the top-left pixel is (0, 0)).
Corners are the four outer corners of the black square, in the order

    0 = top-left, 1 = top-right, 2 = bottom-right, 3 = bottom-left

of the tag's OFFICIAL AprilTag image (``tag36_11_00000.png`` of AprilRobotics/apriltag-imgs, the
image ``apriltag_to_image()`` renders), i.e. clockwise on screen when the tag is seen from the front.
"Top" is the top of that official image. Measured facts this relies on (tests check each):

- ``cv2.aruco.generateImageMarker`` with an AprilTag dictionary draws the official image rotated
  by 180 degrees: ``official == np.rot90(generated, 2)`` for every id of 16h5, 25h9 and 36h11,
  checked against AprilTag's own family tables (36h10 is not in pupil-apriltags to check).
- OpenCV's ``detectMarkers`` returns corners as TL, TR, BR, BL of ITS OWN generated image, so in
  terms of the official image it returns BR, BL, TL, TR: ``ours = opencv[[2, 3, 0, 1]]``.
- AprilTag (pupil-apriltags, ViSP's ground truth) returns BL, BR, TR, TL of the official image
  (counter-clockwise on screen) with +0.5 px offset: ``ours = apriltag[[3, 2, 1, 0]] - 0.5``.

Consequence for a tag made with ``generateImageMarker`` and rendered upright (its generated image's
top edge toward image-up): corner 0 (our "top-left") is the BOTTOM-RIGHT corner of the generated
picture on screen, corner 1 its bottom-left, 2 its top-left, 3 its top-right. Anyone rendering
tags should render the official image (``official_tag_image``) or rotate the generated one by
180 degrees, so that "top" means the same thing to the detector, the simulator and the controller.
The yaw of the tag in the image is then ``atan2(c1 - c0)`` (the direction of its top edge,
left to right), defined over the full circle.
"""

from __future__ import annotations

import math

import numpy as np

from schemas import Point2, TagDetection

# opencv corner i -> our corner: ours = opencv[OPENCV_TO_OURS]; see the module docstring.
OPENCV_TO_OURS = np.array([2, 3, 0, 1])
# AprilTag (pupil, ViSP, the C library's reference outputs): ours = apriltag[APRILTAG_TO_OURS] - 0.5
APRILTAG_TO_OURS = np.array([3, 2, 1, 0])
APRILTAG_PIXEL_OFFSET = 0.5

Roi = tuple[int, int, int, int]  # (x0, y0, x1, y1) pixels, end exclusive


def clip_roi(roi: Roi, width: int, height: int) -> Roi:
    """``roi`` inside a width x height image, at least one pixel wide and high."""
    x0 = min(max(0, int(roi[0])), width - 1)
    y0 = min(max(0, int(roi[1])), height - 1)
    return x0, y0, max(x0 + 1, min(width, int(roi[2]))), max(y0 + 1, min(height, int(roi[3])))


class BadImage(ValueError):
    """The frame cannot be detected on (not 2-D, not uint8, empty)."""


def as_gray(image: np.ndarray) -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.ndim != 2 or image.dtype != np.uint8 or image.size == 0:
        raise BadImage(f"expected a non-empty 2-D uint8 image, got "
                       f"{getattr(image, 'shape', None)} {getattr(image, 'dtype', type(image).__name__)}")
    return np.ascontiguousarray(image)


def quad_center(c: np.ndarray) -> tuple[float, float]:
    """Intersection of the diagonals = the homography image of the tag centre."""
    # Python floats: the same IEEE double arithmetic as numpy's, without its per-scalar overhead
    (x0, y0), (x1, y1), (x2, y2), (x3, y3) = np.asarray(c, dtype=np.float64).tolist()
    d1x, d1y, d2x, d2y = x2 - x0, y2 - y0, x3 - x1, y3 - y1
    den = d1x * d2y - d1y * d2x
    if abs(den) < 1e-12:
        m = np.asarray(c, dtype=np.float64).mean(axis=0)
        return float(m[0]), float(m[1])
    t = ((x1 - x0) * d2y - (y1 - y0) * d2x) / den
    return x0 + t * d1x, y0 + t * d1y


def make_detection(tag_id: int, corners: np.ndarray, family: str, *, decision_margin: float = 0.0,
                   hamming: int = 0) -> TagDetection:
    """``corners``: (4, 2) in OUR order and convention."""
    c = np.asarray(corners, dtype=np.float64).reshape(4, 2)
    cu, cv_ = quad_center(c)
    return TagDetection(
        id=int(tag_id), family=family,  # type: ignore[arg-type]
        corners=[Point2(u=u, v=v) for u, v in c.tolist()],
        center=Point2(u=cu, v=cv_),
        decision_margin=max(0.0, float(decision_margin)), hamming=int(hamming),
    )


def corners_array(det: TagDetection) -> np.ndarray:
    """(4, 2) float array of a detection's corners (TL, TR, BR, BL)."""
    return np.array([[p.u, p.v] for p in det.corners], dtype=np.float64)


def tag_size_px(det: TagDetection) -> float:
    """Mean edge length of the quad, pixels."""
    c = corners_array(det)
    return float(np.mean(np.linalg.norm(c - np.roll(c, -1, axis=0), axis=1)))


def tag_yaw(det: TagDetection) -> float:
    """Direction of the tag's top edge (TL -> TR) in the image, rad in (-pi, pi]; 0 = upright."""
    c = corners_array(det)
    d = c[1] - c[0]
    return math.atan2(d[1], d[0])
