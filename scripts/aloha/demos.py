"""Scripted-expert demos for gym-aloha's TransferCube / Insertion as one LeRobot v3.0 dataset
(`priorvla_jax.sim.aloha.demos.generate`; its arguments are the flags): successful episodes only, resumable
through `<root>.staging/`.

    python scripts/aloha/demos.py --root data/aloha_sim_hard_train --tasks transfer_cube insertion \
        --mode hard --num-episodes 50 --height 224 --width 224
"""

from __future__ import annotations

if __name__ == "__main__":
    from priorvla_jax.errors import run_cli
    from priorvla_jax.sim.aloha import demos

    run_cli(demos.generate, prog="aloha/demos.py")
