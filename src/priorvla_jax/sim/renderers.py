"""Offscreen MuJoCo rendering of one env: the policy's images and, at other sizes, the videos' frames, in one GL
context kept for the env's life. A Hard scene recompiles the model every episode; `bind` uploads the new
model's meshes and textures into the same context instead of making another (half a Hard reset's time
on Mesa's CPU rasteriser: `python scripts/perf/evaluation.py --components`). The pixels are those of
`mujoco.Renderer` (the same calls: a fixed camera, the default MjvOption, every category, flipped rows)."""

from __future__ import annotations

import mujoco
import numpy as np

MAX_GEOM = 10_000  # mujoco.Renderer's default scene size


class Renderers:
    """Renders `model` (rebound with `bind`) at (height, width) with `render`, at any size with `render_view`."""

    def __init__(self, model: mujoco.MjModel, height: int, width: int, enabled: bool = True):
        self.height, self.width, self.enabled = height, width, enabled
        self._gl = mujoco.GLContext(max(width, 1), max(height, 1))
        self._gl.make_current()
        self._context: mujoco.MjrContext | None = None
        self.bind(model)

    def bind(self, model: mujoco.MjModel) -> None:
        """Render `model` from now on (its context is made on first use, with a buffer for every size asked)."""
        self.model = model
        self._scene = mujoco.MjvScene(model, maxgeom=MAX_GEOM)
        self._option = mujoco.MjvOption()
        if self._context is not None:
            self._context.free()
            self._context = None

    def _rendering_context(self, height: int, width: int) -> mujoco.MjrContext:
        self._gl.make_current()
        vis = self.model.vis.global_
        if self._context is not None and (width > vis.offwidth or height > vis.offheight):
            self._context.free()  # its offscreen buffer is too small for this size
            self._context = None
        if self._context is None:
            vis.offwidth, vis.offheight = max(vis.offwidth, width), max(vis.offheight, height)
            self._context = mujoco.MjrContext(self.model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._context)
        return self._context

    def _render(self, data: mujoco.MjData, camera: str, height: int, width: int) -> np.ndarray:
        camera_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if camera_id == -1:
            raise ValueError(f"the model has no camera {camera!r}")
        context = self._rendering_context(height, width)
        cam = mujoco.MjvCamera()
        cam.type, cam.fixedcamid = mujoco.mjtCamera.mjCAMERA_FIXED, camera_id
        mujoco.mjv_updateScene(self.model, data, self._option, None, cam, mujoco.mjtCatBit.mjCAT_ALL.value,
                               self._scene)
        rect = mujoco.MjrRect(0, 0, width, height)
        out = np.empty((height, width, 3), np.uint8)
        mujoco.mjr_render(rect, self._scene, context)
        mujoco.mjr_readPixels(out, None, rect, context)
        return np.ascontiguousarray(out[::-1])  # OpenGL's rows run bottom to top

    def render(self, data: mujoco.MjData, camera: str) -> np.ndarray:
        """uint8 [height, width, 3] of the model's camera `camera` (its MJCF name) in `data`'s state."""
        if not self.enabled:
            raise RuntimeError("this env renders no cameras (its config's cameras are empty)")
        return self._render(data, camera, self.height, self.width)

    def render_view(self, data: mujoco.MjData, camera: str, height: int, width: int) -> np.ndarray:
        """uint8 [height, width, 3] of `camera` at another size than the policy's."""
        return self._render(data, camera, height, width)

    def close(self) -> None:
        if self._context is not None:
            self._context.free()
            self._context = None
        if self._gl is not None:
            self._gl.free()
            self._gl = None
