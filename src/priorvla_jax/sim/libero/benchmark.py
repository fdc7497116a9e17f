"""LIBERO in the evaluation registry (sim/benchmarks.py): its control rate, success as the reward, cameras and
action size, in one place. Its episodes are openpi's LIBERO protocol (suite x task x benchmark initial
state, sim/libero/evaluate.py), not evaluate.py's Easy / Hard scenes, so it names its own client."""

from __future__ import annotations

from priorvla_jax.sim.benchmarks import Benchmark
from priorvla_jax.sim.libero import env as env_lib

BENCHMARK = Benchmark(
    name="libero", action_dim=env_lib.ACTION_DIM, cameras=tuple(env_lib.CAMERAS),
    video_camera="image",  # agentview, as openpi's client records it
    max_reward=1, fps=env_lib.CONTROL_HZ, policy_config=None, client="scripts/libero/evaluate.py",
)
