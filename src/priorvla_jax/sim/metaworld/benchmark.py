"""Meta-World in the evaluation registry (sim/benchmarks.py): its control rate, success as the reward, cameras,
difficulty groups and evaluation defaults, in one place."""

from __future__ import annotations

from priorvla_jax.sim.benchmarks import Benchmark
from priorvla_jax.sim.metaworld import env as env_lib
from priorvla_jax.sim.metaworld import scenes, tasks


def make_env(task, mode, pool, cameras, height, width, max_steps, prompt) -> env_lib.MetaWorldEnv:
    return env_lib.MetaWorldEnv(env_lib.MetaWorldConfig(
        task=task, cameras=tuple(cameras), height=height, width=width,
        scene=scenes.SceneConfig(mode=mode, pool=pool), max_steps=max_steps, prompt=prompt))


BENCHMARK = Benchmark(
    name="metaworld", action_dim=env_lib.ACTION_DIM, cameras=tuple(env_lib.CAMERAS), video_camera="corner",
    max_reward=1, fps=env_lib.CONTROL_HZ, policy_config="pi05_mw_base", tasks=tasks.all_tasks(),
    base_tasks=tasks.BASE_TASKS, make_env=make_env, group=tasks.group,
    defaults={"execute_steps": 4, "temporal_ensemble": None, "max_steps": env_lib.MAX_STEPS, "height": 112,
              "width": 112, "cameras": ["corner"]},
)
