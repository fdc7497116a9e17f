"""The simulated benchmarks: a benchmark-independent core (the evaluation registry `benchmarks`, the episode loop
`rollout`, `evaluate`, `episode`, `appearance`, `demo_writer`, `episode_log`, `stats`, `media`) and one package
per benchmark (`aloha`, `metaworld`, `libero`) that imports the core and never another benchmark; the core
reaches a benchmark only through the registry."""

import os

# Headless rendering: MuJoCo picks its GL backend when it is first imported, so this must run before.
os.environ.setdefault("MUJOCO_GL", "egl")
