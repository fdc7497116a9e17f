"""sim/renderers.py: the env's one GL context renders what a fresh `mujoco.Renderer` of the same model and state
renders (an independent route through MuJoCo's own renderer), pixel for pixel, after Hard scenes rebound it
to recompiled models and at the videos' other sizes."""

from __future__ import annotations

import numpy as np
import pytest

import priorvla_jax.sim  # noqa: F401  (the GL backend, before mujoco is imported)

import mujoco  # noqa: E402  isort: skip

from priorvla_jax.sim import benchmarks  # noqa: E402


def reference(model, data, camera: str, height: int, width: int) -> np.ndarray:
    with mujoco.Renderer(model, height, width) as renderer:
        renderer.update_scene(data, camera=camera)
        return renderer.render()


@pytest.mark.parametrize("benchmark,camera", [("metaworld", "corner"), ("aloha", "cam_high")])
def test_a_rebound_context_renders_what_a_fresh_renderer_does(benchmark, camera):
    bench = benchmarks.get(benchmark)
    env = bench.make_env(bench.base_tasks[0], "hard", "eval", (camera,), 48, 64, 20, None)
    try:
        for seed in (3, 4):  # the second reset recompiles the scene and rebinds the context
            env.reset(seed)
            renderers = env._renderers
            mjcf = mjcf_camera(benchmark, camera)
            np.testing.assert_array_equal(renderers.render(env.data, mjcf), reference(env.model, env.data, mjcf, 48, 64))
            np.testing.assert_array_equal(renderers.render_view(env.data, mjcf, 90, 120),
                                          reference(env.model, env.data, mjcf, 90, 120))
        assert renderers is env._renderers  # one context for the env's life
    finally:
        env.close()


def mjcf_camera(benchmark: str, camera: str) -> str:
    if benchmark == "metaworld":
        from priorvla_jax.sim.metaworld import env as env_lib
    else:
        from priorvla_jax.sim.aloha import env as env_lib
    return env_lib.CAMERAS[camera]
