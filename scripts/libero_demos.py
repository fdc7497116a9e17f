"""Scripted LIBERO demos as one LeRobot v3.0 dataset in openpi's LIBERO layout (`image`, `wrist_image`,
`state`, `actions`, task; what the `priorvla_libero_*` configs read), from the waypoint experts
(`priorvla_jax.sim.libero.demos.generate`; its arguments are the flags). Successful episodes only,
resumable through `<root>.staging/`.

    python scripts/libero_demos.py --root data/libero_object_demos --suite libero_object --num-episodes 10
    python scripts/libero_demos.py --root data/libero_spatial_demos --suite libero_spatial --tasks 0 1 2 \
        --num-episodes 5 --resolution 256 --workers 2

Train on it with e.g. `python train.py priorvla_libero_object --data.dataset.root data/libero_object_demos`
(docs/libero.md).
"""

from __future__ import annotations

if __name__ == "__main__":
    import tyro

    from priorvla_jax.sim.libero import demos

    tyro.cli(demos.generate)
