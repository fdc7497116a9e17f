"""Meta-World's scripted policies as demonstrators, recorded through `MetaWorldEnv`.

The scripted policy of each task (`metaworld.policies`, named by LeRobot's table) reads the env's full
observation, goal included; the recorded requests carry only what a policy may see (images, hand xyz,
gripper). Demos may be noise-injected (DART-style): the executed action is the expert's plus Gaussian
noise on the hand motion, and the recorded action is the expert's own at the state reached, so the data
shows how to come back from states off the expert's path. The expert is a feedback policy, so its label
at a perturbed state is as good as at its own.
"""

from __future__ import annotations

import warnings

import numpy as np

from priorvla_jax.sim.episode import Episode
from priorvla_jax.sim.metaworld import env as env_lib
from priorvla_jax.sim.metaworld import tasks


def make_expert(task: str):
    """The task's scripted policy; .get_action(full_obs[39]) -> action [4]."""
    import metaworld.policies

    return getattr(metaworld.policies, tasks.expert_class_name(task))()


def expert_action(expert, full_obs: np.ndarray) -> np.ndarray:
    """The expert's action [4] float32, clipped to the env's [-1, 1] (what the env executes)."""
    with warnings.catch_warnings():  # "Constant(s) may be too high": the env clips, as we do here
        warnings.simplefilter("ignore", UserWarning)
        a = expert.get_action(full_obs)
    return np.clip(np.asarray(a, np.float64), -1.0, 1.0).astype(np.float32)


def run_expert(env: env_lib.MetaWorldEnv, seed: int, *, noise: float = 0.0, extra_steps: int = 5) -> Episode:
    """Runs the task's expert for episode `seed`, recording every request and the expert's action.

    noise: standard deviation of the Gaussian noise added to the executed hand motion (action units, the
      env's [-1, 1]); the recorded action is the expert's. Seeded by the episode.
    extra_steps: steps recorded after the first success (the policy learns to hold the end state); the
      episode also ends at the env's step cap.
    """
    expert = make_expert(env.config.task)
    obs = env.reset(seed)
    rng = np.random.default_rng([int(seed), 0xDA27])
    states, actions, images = [], [], {c: [] for c in env.config.cameras}
    success, left = False, None
    while True:
        a = expert_action(expert, env.full_obs)
        states.append(obs["state"])
        for c, img in obs["images"].items():
            images[c].append(img)
        actions.append(a)
        executed = a.astype(np.float64)
        if noise > 0:
            executed[:3] += rng.normal(0.0, noise, 3)
        res = env.step(np.clip(executed, -1.0, 1.0))
        obs = res.observation
        if res.success and not success:
            success, left = True, extra_steps
        if success:
            left -= 1
            if left < 0:
                break
        if env.t >= env.config.max_steps:
            break
    return Episode(seed=int(seed), states=np.stack(states), actions=np.stack(actions),
                   images={c: np.stack(v) for c, v in images.items()}, prompt=env.config.task_prompt,
                   success=success, max_reward=env.max_reward)
