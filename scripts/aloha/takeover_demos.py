"""Expert takeover demos from a base policy's own episodes (`priorvla_jax.sim.aloha.takeover_demos.generate`; its
arguments are the flags): the policy drives, the scripted expert is re-planned from the simulator's state at
each switch step and finishes; the successful takeovers (the expert's part) become a LeRobot v3.0 dataset,
after the base's demos with --with-demos. Resumable through `<root>.staging/`.

    python scripts/aloha/takeover_demos.py --root data/aloha_sim_takeover \
        --checkpoint pretrained/pi05_sim_base --with-demos data/aloha_sim_hard_train --seeds-per-task 40
"""

from __future__ import annotations

if __name__ == "__main__":
    from priorvla_jax.errors import run_cli
    from priorvla_jax.sim.aloha import takeover_demos

    run_cli(takeover_demos.generate, prog="aloha/takeover_demos.py")
