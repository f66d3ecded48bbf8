"""Lens models: raw (distorted) pixels <-> normalized image coordinates, as ROS and OpenCV name them.

Pure numpy/OpenCV, no bus: the controller undistorts detected corners with it
(:meth:`Lens.undistort`), the sim builds its distorted camera with it, the tests check it against
``cv2.projectPoints``. Normalized coordinates are those of the ideal pinhole, x = X/Z, y = Y/Z in
the camera optical frame (thesis eq. 2.6 before the intrinsics); pixels follow OpenCV's
pixel-centre convention, u = fx x_d + cx, v = fy y_d + cy with (x_d, y_d) the distorted point.

Models (:data:`schemas.messages.DISTORTION_COEFFS` gives the coefficient counts):

- ``plumb_bob`` (k1, k2, p1, p2[, k3]) and ``rational_polynomial`` (k1, k2, p1, p2, k3, k4, k5,
  k6), OpenCV's ``projectPoints``: r^2 = x^2 + y^2,
  radial = (1 + k1 r^2 + k2 r^4 + k3 r^6) / (1 + k4 r^2 + k5 r^4 + k6 r^6),
  x_d = x radial + 2 p1 x y + p2 (r^2 + 2 x^2), y_d = y radial + p1 (r^2 + 2 y^2) + 2 p2 x y.
- ``equidistant`` (k1..k4), OpenCV's ``cv2.fisheye``: theta = atan(r),
  theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8), (x_d, y_d) = theta_d / r (x, y).

Undistortion has no closed form: OpenCV iterates. ``cv2.undistortPoints`` runs a fixed 5
iterations by default, which leaves 194 px of error in the corner of a k1 = -0.3, k2 = 0.09 lens
on the sim's 640x480 / 100 deg camera; here it runs up to :data:`UNDISTORT_ITERATIONS` with an
epsilon of 1e-12 (still 2.9e-4 px off near the left and right edges: the fixed point converges
slowly there), then Newton
steps on the forward model take the round trip distort(undistort(p)) below 1e-9 px over the
whole 640x480 image (plumb_bob, rational_polynomial and equidistant lenses:
tests/common/test_lens.py). A lens whose model folds over inside the image (no inverse) is not
a lens: the result there is OpenCV's, whatever it is.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from schemas.messages import DISTORTION_COEFFS, CameraInfo

UNDISTORT_ITERATIONS = 200  # OpenCV's fixed-point iterations (a cap: EPS stops it earlier)
NEWTON_STEPS = 6  # the polish after OpenCV (module docstring); 3 suffice on the tested lenses
_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, UNDISTORT_ITERATIONS, 1e-12)


def parse_distortion(text: str) -> tuple[str, tuple[float, ...]]:
    """``MODEL:c1,c2,...`` (e.g. ``plumb_bob:-0.3,0.09,0,0,0``) -> (model, coefficients). Raises
    ValueError with the known models and the expected count."""
    model, sep, rest = text.partition(":")
    model = model.strip()
    if model not in DISTORTION_COEFFS:
        raise ValueError(f"distortion {text!r}: unknown model {model!r} (known: "
                         f"{', '.join(DISTORTION_COEFFS)}; format MODEL:k1,k2,...)")
    try:
        coeffs = tuple(float(c) for c in rest.split(",")) if sep and rest.strip() else ()
    except ValueError:
        raise ValueError(f"distortion {text!r}: coefficients must be comma-separated numbers") from None
    counts = DISTORTION_COEFFS[model]
    if len(coeffs) not in counts or not all(np.isfinite(coeffs)):
        raise ValueError(f"distortion {text!r}: {model} takes {' or '.join(map(str, counts))} "
                         f"finite coefficients, got {len(coeffs)}")
    return model, coeffs


@dataclass(frozen=True, slots=True)
class Lens:
    """Intrinsics (pixels) and a distortion model with its coefficients (empty = none)."""

    fx: float
    fy: float
    cx: float
    cy: float
    model: str = "plumb_bob"
    coeffs: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        counts = DISTORTION_COEFFS.get(self.model)
        if counts is None:
            raise ValueError(f"unknown distortion model {self.model!r} "
                             f"(known: {', '.join(DISTORTION_COEFFS)})")
        if self.coeffs and len(self.coeffs) not in counts:
            raise ValueError(f"distortion model {self.model} takes {' or '.join(map(str, counts))} "
                             f"coefficients, got {len(self.coeffs)}")

    @classmethod
    def from_info(cls, info: CameraInfo) -> Lens:
        return cls(fx=info.fx, fy=info.fy, cx=info.cx, cy=info.cy, model=info.distortion_model,
                   coeffs=tuple(float(c) for c in info.distortion))

    @property
    def is_pinhole(self) -> bool:
        """All coefficients zero: pixels and normalized coordinates are one affine map apart."""
        return not any(self.coeffs)

    def pinhole(self) -> Lens:
        """The same intrinsics without distortion (what a controller that ignores the lens uses)."""
        return Lens(self.fx, self.fy, self.cx, self.cy, self.model, ())

    @property
    def K(self) -> np.ndarray:  # noqa: N802 - the usual name
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def undistort(self, uv_px: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
        """Raw pixels (N x 2) -> normalized undistorted coordinates (N x 2, float64)."""
        uv = np.asarray(uv_px, dtype=np.float64).reshape(-1, 2)
        if self.is_pinhole:  # the fast path: no OpenCV call, no iteration
            return np.column_stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy])
        src = uv.reshape(-1, 1, 2)
        D = np.asarray(self.coeffs, dtype=np.float64)
        if self.model == "equidistant":
            out = cv2.fisheye.undistortPoints(src, self.K, D, criteria=_CRITERIA)
        else:
            out = cv2.undistortPoints(src, self.K, D, criteria=_CRITERIA)
        target = np.column_stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy])
        return self._newton(out.reshape(-1, 2), target)

    def _newton(self, xy: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Polish OpenCV's answer with Newton steps on distort_normalized(xy) = target: OpenCV's
        fixed-point iteration converges slowly near the border of a strong lens (2.9e-4 px left
        after 200 iterations at k1 = -0.3, k2 = 0.09); two or three Newton steps reach 1e-12 px.
        Jacobian by forward differences (step 1e-7: it only slows convergence, not the result)."""
        h = 1e-7
        f = max(self.fx, self.fy)
        xy = xy.copy()
        todo = np.flatnonzero(np.abs(self.distort_normalized(xy) - target).max(axis=1) * f > 1e-12)
        for _ in range(NEWTON_STEPS):  # only on the points OpenCV left unconverged (a few %)
            if todo.size == 0:
                break
            p, tgt = xy[todo], target[todo]
            d = self.distort_normalized(p)
            r = d - tgt
            jx = (self.distort_normalized(p + (h, 0.0)) - d) / h  # d(xd, yd)/dx
            jy = (self.distort_normalized(p + (0.0, h)) - d) / h  # d(xd, yd)/dy
            det = jx[:, 0] * jy[:, 1] - jy[:, 0] * jx[:, 1]
            ok = np.abs(det) > 1e-12  # a folded lens (no inverse there): keep OpenCV's answer
            det = np.where(ok, det, 1.0)
            dx = (jy[:, 1] * r[:, 0] - jy[:, 0] * r[:, 1]) / det
            dy = (-jx[:, 1] * r[:, 0] + jx[:, 0] * r[:, 1]) / det
            p = p - np.column_stack([np.where(ok, dx, 0.0), np.where(ok, dy, 0.0)])
            xy[todo] = p
            todo = todo[ok & (np.abs(self.distort_normalized(p) - tgt).max(axis=1) * f > 1e-12)]
        return xy

    def distort_normalized(self, xy: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
        """Normalized undistorted (N x 2) -> normalized distorted (x_d, y_d) (N x 2): the model's
        equations (module docstring), in numpy; the tests check them against OpenCV."""
        p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
        if self.is_pinhole:
            return p.copy()
        x, y = p[:, 0], p[:, 1]
        r2 = x * x + y * y
        k = list(self.coeffs)
        if self.model == "equidistant":
            k1, k2, k3, k4 = k
            r = np.sqrt(r2)
            th = np.arctan(r)
            t2 = th * th
            th_d = th * (1.0 + t2 * (k1 + t2 * (k2 + t2 * (k3 + t2 * k4))))
            scale = np.divide(th_d, r, out=np.ones_like(r), where=r > 1e-12)  # -> 1 at the centre
            return np.column_stack([x * scale, y * scale])
        k += [0.0] * (8 - len(k))
        k1, k2, p1, p2, k3, k4, k5, k6 = k
        radial = (1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))) / (1.0 + r2 * (k4 + r2 * (k5 + r2 * k6)))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.column_stack([xd, yd])

    def distort(self, xy: np.ndarray | Sequence[Sequence[float]]) -> np.ndarray:
        """Normalized undistorted coordinates (N x 2) -> raw pixels (N x 2): the forward
        projection of the lens (for the sim, the goal's corners shown to clients, tests)."""
        d = self.distort_normalized(xy)
        return np.column_stack([self.fx * d[:, 0] + self.cx, self.fy * d[:, 1] + self.cy])

    def problem(self, width: int, height: int) -> str | None:
        """Why this lens is no usable camera model over a ``width`` x ``height`` image (None when
        it is): the model must be invertible there, or undistorted points mean nothing. Checked
        on the border and the diagonals (a fold shows as a round trip that does not come back)."""
        if self.is_pinhole:
            return None
        t = np.linspace(0.0, 1.0, 33)
        w, h = width - 1.0, height - 1.0
        z = np.zeros_like(t)
        pts = np.concatenate([np.column_stack([t * w, z]), np.column_stack([t * w, z + h]),
                              np.column_stack([z, t * h]), np.column_stack([z + w, t * h]),
                              np.column_stack([t * w, t * h]), np.column_stack([t * w, (1 - t) * h])])
        with np.errstate(all="ignore"):
            err = float(np.abs(self.distort(self.undistort(pts)) - pts).max())
        if not np.isfinite(err) or err > 1e-3:
            return (f"distortion {self.model} {list(self.coeffs)} is not invertible over the "
                    f"{width}x{height} image (round trip off by {err:.3g} px): not a lens model")
        return None
