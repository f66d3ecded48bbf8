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

``lens_maps`` (:class:`services.sim.distortion.LensMaps`): the rendered pinhole image is flipped,
then remapped to the distorted camera's image (which does the block mean itself when S > 1).
"""

from __future__ import annotations

import cv2
import mujoco
import numpy as np

from services.sim.distortion import LensMaps


class GrayRenderer:
    """``update(data, camera_id, option)``, then edit :attr:`scene` if needed, then ``render()``.
    The GL context is bound to the creating thread."""

    def __init__(self, model: mujoco.MjModel, height: int, width: int, max_geom: int = 10000, *,
                 supersample: int = 1, lens_maps: LensMaps | None = None) -> None:
        if supersample < 1:
            raise ValueError(f"supersample {supersample}: must be >= 1")
        self.out_size = (width, height)
        self.lens_maps = lens_maps
        self.supersample = supersample
        width, height = width * supersample, height * supersample  # what GL renders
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

    def update(self, data: mujoco.MjData, camera_id: int, option: mujoco.MjvOption) -> None:
        self._camera.fixedcamid = camera_id
        mujoco.mjv_updateScene(self.model, data, option, None, self._camera,
                               mujoco.mjtCatBit.mjCAT_ALL.value, self.scene)

    def render(self) -> np.ndarray:
        """The scene as a new (H, W) uint8 array, row 0 = top."""
        if self._mjr is None or self._context is None:
            raise RuntimeError("render after close")
        gl = self._gl
        self._context.make_current()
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
        if self._mjr is not None and self._context is not None:
            self._context.make_current()
            self._mjr.free()
        self._mjr = None
        if self._context is not None:
            self._context.free()
        self._context = None
