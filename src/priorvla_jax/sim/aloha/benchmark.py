"""Simulated ALOHA in the evaluation registry (sim/benchmarks.py): its control rate, reward ladder, cameras and
evaluation defaults, in one place."""

from __future__ import annotations

from priorvla_jax.sim.aloha import env as env_lib
from priorvla_jax.sim.aloha import scenes
from priorvla_jax.sim.benchmarks import Benchmark


def make_env(task, mode, pool, cameras, height, width, max_steps, prompt) -> env_lib.AlohaSimEnv:
    return env_lib.AlohaSimEnv(env_lib.SimConfig(task=task, cameras=tuple(cameras), height=height, width=width,
                                                 scene=scenes.SceneConfig(mode=mode, pool=pool),
                                                 max_steps=max_steps, prompt=prompt))


BENCHMARK = Benchmark(
    name="aloha", action_dim=14, cameras=tuple(env_lib.CAMERAS), video_camera="cam_high",
    max_reward=env_lib.MAX_REWARD, fps=env_lib.CONTROL_HZ, policy_config="pi05_sim_base",
    tasks=scenes.TASKS, base_tasks=scenes.BASE_TASKS, make_env=make_env,
    # The shipped ALOHA models' settings (pi05_sim_base and its adaptations: 112 px, k chosen on train-pool
    # validation seeds, docs/aloha.md), not pi0.5's 224 px.
    defaults={"execute_steps": 25, "temporal_ensemble": None, "max_steps": env_lib.MAX_STEPS, "height": 112,
              "width": 112, "cameras": list(env_lib.CAMERAS)},
)
