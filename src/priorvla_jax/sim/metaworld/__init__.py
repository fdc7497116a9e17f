"""Meta-World (Sawyer, 50 tasks) for demos and evaluation: the CPU-scale pretrain-then-adapt benchmark.

tasks.py names the tasks, their prompts, difficulty groups and the ML45 split; scenes.py the Easy / Hard
appearances; env.py the seeded env behind `metaworld` requests; experts.py the scripted policies; demos.py
the LeRobot demos.
"""

import os

# Headless rendering: MuJoCo picks its GL backend when it is first imported, so this must run before.
os.environ.setdefault("MUJOCO_GL", "egl")
