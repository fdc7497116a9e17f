"""Simulated bimanual ALOHA (gym-aloha's TransferCube and Insertion) for demos and evaluation."""

import os

# Headless rendering: MuJoCo picks its GL backend when it is first imported, so this must run before.
os.environ.setdefault("MUJOCO_GL", "egl")
