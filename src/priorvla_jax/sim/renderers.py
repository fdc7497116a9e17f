"""The MuJoCo renderers of one env's model: one at the policy's image size (when it renders cameras at all) and,
made on first use, one per other size asked for (rollout videos to watch). Every benchmark's MuJoCo env
holds one and remakes it with its model."""

from __future__ import annotations

import mujoco
import numpy as np


class Renderers:
    """Offscreen renderers of `model`: `render` at (height, width), `render_view` at any size."""

    def __init__(self, model: mujoco.MjModel, height: int, width: int, enabled: bool = True):
        self.model = model
        self._main = mujoco.Renderer(model, height, width) if enabled else None
        self._views: dict[tuple[int, int], mujoco.Renderer] = {}

    def render(self, data: mujoco.MjData, camera: str) -> np.ndarray:
        """uint8 [height, width, 3] of the model's camera `camera` (its MJCF name) in `data`'s state."""
        if self._main is None:
            raise RuntimeError("this env renders no cameras (its config's cameras are empty)")
        self._main.update_scene(data, camera=camera)
        return self._main.render()

    def render_view(self, data: mujoco.MjData, camera: str, height: int, width: int) -> np.ndarray:
        """uint8 [height, width, 3] of `camera` at another size than the policy's."""
        renderer = self._views.get((height, width))
        if renderer is None:  # the model's offscreen buffer bounds what a renderer may be made at
            self.model.vis.global_.offwidth = max(self.model.vis.global_.offwidth, width)
            self.model.vis.global_.offheight = max(self.model.vis.global_.offheight, height)
            renderer = self._views[(height, width)] = mujoco.Renderer(self.model, height, width)
        renderer.update_scene(data, camera=camera)
        return renderer.render()

    def close(self) -> None:
        for renderer in ([self._main] if self._main is not None else []) + list(self._views.values()):
            renderer.close()
        self._main, self._views = None, {}
