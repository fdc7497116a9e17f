"""Scripted Meta-World demos as one LeRobot v3.0 dataset (`priorvla_jax.sim.metaworld.demos.generate`; its
arguments are the flags): successful episodes only, resumable through `<root>.staging/`.

    python scripts/metaworld/demos.py --root data/metaworld_base --modes easy hard --num-episodes 15
    python scripts/metaworld/demos.py --root data/mw_heldout --tasks door-lock door-unlock --modes easy
"""

from __future__ import annotations

if __name__ == "__main__":
    from priorvla_jax.errors import run_cli
    from priorvla_jax.sim.metaworld import demos

    run_cli(demos.generate, prog="metaworld/demos.py")
