"""Offscreen mono8 rendering of one MuJoCo camera.

What ``mujoco.Renderer`` does (the same GL context, MjrContext, scene and render call, so the
pixels are the same bit for bit), with a cheaper readback for a gray image: the offscreen buffer
is read as RGBA (the GL driver's native layout, a plain copy; ``mjr_readPixels`` reads packed
RGB, which Mesa's llvmpipe converts pixel by pixel), then converted with OpenCV's RGB-to-gray
weights and flipped to row 0 = top. Measured at 640x480 on llvmpipe: readback + conversion
0.19 ms instead of 0.46 ms (mjr_readPixels + flipud + cvtColor).

``supersample`` S > 1 renders S*W x S*H and averages each S x S block (``cv2.INTER_AREA`` at an
integer factor is the exact block mean): the pixel integrates over its area like a sensor's. The
optical centre stays put: output pixel i covers fine pixels S*i .. S*i + S - 1, whose mean centre
is S*i + (S - 1) / 2, the fine-grid point of output coordinate i under the pixel-centre
convention (fine = S * (i + 0.5) - 0.5).

``windowed`` (with S > 1): the frame is rendered once at W x H (point-sampled) and only the windows
passed to ``render(windows)`` (the tags' neighbourhoods, chosen by the simulator) again at S x their
size, with the GL frustum narrowed to each window (an off-centre frustum through the same fine-grid
pixel centres as the whole S x render), block-averaged and pasted in. The pixels inside a window
are those of the whole-frame supersampled render (within 1 gray level: measured max 1, the
projection matrices differ in rounding); the cost is one W x H render plus the windows' area at S^2.

When the caller knows that everything outside the windows is plain ground (``render(windows,
ground_only=True)``: the simulator checks that the whole view lies on the ground plane), the
point-sampled pass is skipped: the frame is filled with the ground's gray level and only the windows
are rendered. That level is learnt from the first such frame, rendered in full: its pixels outside
the windows must all be one value (a flat ground under a directional light and ambient light is),
else the renderer never skips the pass. The same pixels bit for bit (tests/sim/test_sim_render.py)
for the windows' area at S^2 alone: at 640x480 1.7-5.6 ms a frame instead of 6.5-11 (2.5-0.5 m
above a tag, ``python bench/render.py``), less than the point-sampled camera's 2.8-3.9 from 1.5 m.

``lens_maps`` (:class:`services.sim.distortion.LensMaps`): the rendered pinhole image is flipped,
then remapped to the distorted camera's image (which does the block mean itself when S > 1).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import mujoco
import numpy as np

from services.sim.distortion import LensMaps

Window = tuple[int, int, int, int]  # x0, y0, x1, y1: output pixels, end exclusive, row 0 = top


def _one_level_outside(img: np.ndarray, windows: Sequence[Window]) -> int | None:
    """The one gray level of ``img`` outside ``windows``, or None when there are several."""
    outside = np.ones(img.shape, bool)
    for x0, y0, x1, y1 in windows:
        outside[y0:y1, x0:x1] = False
    vals = img[outside]
    if vals.size == 0 or (vals != vals[0]).any():
        return None
    return int(vals[0])


class GrayRenderer:
    """``update(data, camera_id, option)``, then edit :attr:`scene` if needed, then ``render()``.
    The GL context is bound to the creating thread."""

    def __init__(self, model: mujoco.MjModel, height: int, width: int, max_geom: int = 10000, *,
                 supersample: int = 1, lens_maps: LensMaps | None = None, windowed: bool = False,
                 skip_ground_pass: bool = True) -> None:
        if supersample < 1:
            raise ValueError(f"supersample {supersample}: must be >= 1")
        if windowed and lens_maps is not None:
            raise ValueError("windowed supersampling is for a pinhole camera (no lens maps)")
        self.out_size = (width, height)
        self.lens_maps = lens_maps
        self.supersample = supersample
        self.windowed = windowed and supersample > 1
        self.frame_size = (width, height)  # the point-sampled pass of a windowed renderer
        width, height = width * supersample, height * supersample  # what GL renders (at most)
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise ValueError(f"image {width}x{height} exceeds the model's offscreen buffer "
                             f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}")
        if mujoco.GLContext is None:
            raise RuntimeError("no OpenGL backend: set MUJOCO_GL=egl or osmesa")
        from OpenGL import GL  # after mujoco picked the platform (PYOPENGL_PLATFORM)

        self._gl = GL
        self.model, self.height, self.width = model, height, width
        self.scene = mujoco.MjvScene(model=model, maxgeom=max_geom)
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._context: mujoco.GLContext | None = mujoco.GLContext(width, height)
        self._context.make_current()
        font = mujoco.mjtFontScale.mjFONTSCALE_150.value
        self._mjr: mujoco.MjrContext | None = mujoco.MjrContext(model, font)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._mjr)
        if self._mjr.offSamples > 0:
            raise ValueError("multisampled offscreen buffers are not supported (set offsamples=0)")
        self._rgba = np.empty((height, width, 4), np.uint8)
        self._gray = np.empty((height, width), np.uint8)
        # ground_only frames: the ground's gray level, learnt from the first (None: not one level)
        self._ground: int | None = None
        self._ground_learnt = False
        self.skip_ground_pass = skip_ground_pass  # False: render the pass anyway (bench/render.py)
        self.skipped_passes = 0  # point-sampled passes not rendered (ground_only frames)

    def update(self, data: mujoco.MjData, camera_id: int, option: mujoco.MjvOption) -> None:
        self._camera.fixedcamid = camera_id
        mujoco.mjv_updateScene(self.model, data, option, None, self._camera,
                               mujoco.mjtCatBit.mjCAT_ALL.value, self.scene)

    def _read_gray(self, w: int, h: int) -> np.ndarray:
        """The w x h lower-left part of the offscreen buffer as gray, GL's row order (bottom first)."""
        gl = self._gl
        gl.glBindFramebuffer(gl.GL_READ_FRAMEBUFFER, self._mjr.offFBO)
        gl.glReadBuffer(gl.GL_COLOR_ATTACHMENT0)
        gl.glPixelStorei(gl.GL_PACK_ALIGNMENT, 1)
        rgba = self._rgba.reshape(-1)[: h * w * 4].reshape(h, w, 4)
        gl.glReadPixels(0, 0, w, h, gl.GL_RGBA, gl.GL_UNSIGNED_BYTE, rgba)
        gray = self._gray.reshape(-1)[: h * w].reshape(h, w)
        cv2.cvtColor(rgba, cv2.COLOR_RGBA2GRAY, dst=gray)
        return gray

    def _render_windowed(self, windows: Sequence[Window], ground_only: bool) -> np.ndarray:
        """One point-sampled W x H pass (or, ``ground_only``, the ground's level), then each window
        at S x (see the module docstring)."""
        W, H = self.frame_size
        S = self.supersample
        windows = [(max(0, x0), max(0, y0), min(W, x1), min(H, y1)) for x0, y0, x1, y1 in windows]
        if not self.skip_ground_pass or any(x1 - x0 < 2 or y1 - y0 < 2 for x0, y0, x1, y1 in windows):
            ground_only = False  # (a sliver of a tag at the border: only the full pass draws it)
        if ground_only and self._ground is not None:
            out = np.full((H, W), self._ground, np.uint8)
            self.skipped_passes += 1
        else:
            mujoco.mjr_render(mujoco.MjrRect(0, 0, W, H), self.scene, self._mjr)
            out = cv2.flip(self._read_gray(W, H), 0)
            if ground_only and not self._ground_learnt:
                self._ground, self._ground_learnt = _one_level_outside(out, windows), True
        cams = [self.scene.camera[0], self.scene.camera[1]]
        saved = [(c.frustum_center, c.frustum_width, c.frustum_bottom, c.frustum_top) for c in cams]
        try:
            for x0, y0, x1, y1 in windows:
                if x1 - x0 < 2 or y1 - y0 < 2:
                    continue
                for c, (ctr, hw, bot, top) in zip(cams, saved, strict=True):
                    # the full frame's near-plane extent; pixel edge u (0..W) -> x, row edge v -> y
                    half = hw if hw > 0 else 0.5 * (W / H) * (top - bot)
                    xl, xr = (ctr - half + 2 * half * u / W for u in (x0, x1))
                    yt, yb = (top - (top - bot) * v / H for v in (y0, y1))
                    c.frustum_center, c.frustum_width = 0.5 * (xl + xr), 0.5 * (xr - xl)
                    c.frustum_bottom, c.frustum_top = yb, yt
                w, h = S * (x1 - x0), S * (y1 - y0)
                mujoco.mjr_render(mujoco.MjrRect(0, 0, w, h), self.scene, self._mjr)
                fine = self._read_gray(w, h)
                small = cv2.resize(fine, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
                out[y0:y1, x0:x1] = small[::-1]
        finally:
            for c, (ctr, hw, bot, top) in zip(cams, saved, strict=True):
                c.frustum_center, c.frustum_width, c.frustum_bottom, c.frustum_top = ctr, hw, bot, top
        return out

    def render(self, windows: Sequence[Window] = (), *, ground_only: bool = False) -> np.ndarray:
        """The scene as a new (H, W) uint8 array, row 0 = top. ``windows`` (x0, y0, x1, y1), pixels,
        end exclusive: the parts a windowed renderer supersamples (ignored otherwise);
        ``ground_only``: all outside them is plain ground (module docstring)."""
        if self._mjr is None or self._context is None:
            raise RuntimeError("render after close")
        gl = self._gl
        self._context.make_current()
        if self.windowed:
            return self._render_windowed(windows, ground_only)
        mujoco.mjr_render(self._rect, self.scene, self._mjr)
        gl.glBindFramebuffer(gl.GL_READ_FRAMEBUFFER, self._mjr.offFBO)
        gl.glReadBuffer(gl.GL_COLOR_ATTACHMENT0)
        gl.glPixelStorei(gl.GL_PACK_ALIGNMENT, 1)
        gl.glReadPixels(0, 0, self.width, self.height, gl.GL_RGBA, gl.GL_UNSIGNED_BYTE, self._rgba)
        cv2.cvtColor(self._rgba, cv2.COLOR_RGBA2GRAY, dst=self._gray)
        if self.lens_maps is not None:
            return self.lens_maps.apply(cv2.flip(self._gray, 0))
        if self.supersample > 1:  # the block means, then the flip (both exact, in either order)
            return cv2.flip(cv2.resize(self._gray, self.out_size, interpolation=cv2.INTER_AREA), 0)
        return cv2.flip(self._gray, 0)  # GL's row 0 is the bottom

    def close(self) -> None:
        """Free the GL objects in this renderer's own context, then the context."""
        if self._mjr is not None and self._context is not None:
            self._context.make_current()
            self._mjr.free()
        self._mjr = None
        if self._context is not None:
            self._context.free()
        self._context = None

    def __del__(self) -> None:
        # A renderer dropped without close(): MjrContext's own finalizer would free its textures and
        # framebuffer by id in whatever context is current, i.e. another renderer's (GL names are per
        # context and numbered alike), and that renderer's next frame came out garbled (measured: a
        # Simulator replaced by a new one rendered max level 85 instead of 255).
        try:
            self.close()
        except Exception:  # interpreter shutdown: GL may be gone already
            pass
