"""The simulated benchmarks the evaluation client runs, by name: what differs between them (tasks, envs,
cameras, action size, reward ladder, the evaluation defaults), so that evaluate.py is one core for all.

A benchmark's defaults are the last resort of an evaluation setting: the value the user passes comes first,
then the policy's own (the "evaluation" of its made.json, or the server's metadata), then these.
"""

from __future__ import annotations

from collections.abc import Callable
import dataclasses
from typing import Any

from priorvla_jax.errors import SettingError


@dataclasses.dataclass(frozen=True)
class Benchmark:
    """One benchmark.

    Attributes:
        name: what `--benchmark` names.
        tasks: every task an evaluation may name.
        base_tasks: the shipped base's tasks (an evaluation's default).
        action_dim: the env's action size.
        cameras: every camera name an env renders.
        video_camera: the camera the videos record by default.
        max_reward: the top of the env's reward ladder (ALOHA's 4; Meta-World's success, 1).
        policy_config: the config of the shipped base (an in-process checkpoint's default).
        defaults: the evaluation settings when neither the user nor the policy gives them.
        make_env: (task, mode, pool, cameras, height, width, max_steps, prompt) -> env.
        fps: the env's control rate, steps per second (videos play at it: real time).
        group: task -> difficulty group (None: no groups).
    """

    name: str
    tasks: tuple[str, ...]
    base_tasks: tuple[str, ...]
    action_dim: int
    cameras: tuple[str, ...]
    video_camera: str
    max_reward: int
    policy_config: str
    defaults: dict[str, Any]
    make_env: Callable[..., Any]
    fps: float
    group: Callable[[str], str] | None = None


def _aloha() -> Benchmark:
    from priorvla_jax.sim.aloha import env as env_lib
    from priorvla_jax.sim.aloha import scenes

    def make_env(task, mode, pool, cameras, height, width, max_steps, prompt):
        return env_lib.AlohaSimEnv(env_lib.SimConfig(task=task, cameras=tuple(cameras), height=height, width=width,
                                                     scene=scenes.SceneConfig(mode=mode, pool=pool),
                                                     max_steps=max_steps, prompt=prompt))

    # The shipped ALOHA models' settings (pi05_sim_base and its adaptations: 112 px, k chosen on
    # train-pool validation seeds, docs/sim.md), not pi0.5's 224 px.
    defaults = {"execute_steps": 25, "temporal_ensemble": None, "max_steps": env_lib.MAX_STEPS, "height": 112,
                "width": 112, "cameras": list(env_lib.CAMERAS)}
    return Benchmark(name="aloha", tasks=scenes.TASKS, base_tasks=scenes.BASE_TASKS, action_dim=14,
                     cameras=tuple(env_lib.CAMERAS), video_camera="cam_high", max_reward=env_lib.MAX_REWARD,
                     policy_config="pi05_sim_base", defaults=defaults, make_env=make_env,
                     fps=1 / env_lib.CONTROL_DT)


def _metaworld() -> Benchmark:
    from priorvla_jax.sim.metaworld import env as env_lib
    from priorvla_jax.sim.metaworld import scenes, tasks

    def make_env(task, mode, pool, cameras, height, width, max_steps, prompt):
        return env_lib.MetaWorldEnv(env_lib.MetaWorldConfig(
            task=task, cameras=tuple(cameras), height=height, width=width,
            scene=scenes.SceneConfig(mode=mode, pool=pool), max_steps=max_steps, prompt=prompt))

    defaults = {"execute_steps": 4, "temporal_ensemble": None, "max_steps": env_lib.MAX_STEPS, "height": 112,
                "width": 112, "cameras": ["corner"]}
    return Benchmark(name="metaworld", tasks=tasks.all_tasks(), base_tasks=tasks.BASE_TASKS,
                     action_dim=env_lib.ACTION_DIM, cameras=tuple(env_lib.CAMERAS), video_camera="corner",
                     max_reward=1, policy_config="pi05_mw_base", defaults=defaults, make_env=make_env,
                     fps=env_lib.CONTROL_HZ, group=tasks.group)


_FACTORIES = {"aloha": _aloha, "metaworld": _metaworld}
NAMES = tuple(_FACTORIES)


def get(name: str) -> Benchmark:
    if name not in _FACTORIES:
        raise SettingError(f"unknown benchmark {name!r}; benchmarks: {list(_FACTORIES)}")
    return _FACTORIES[name]()
