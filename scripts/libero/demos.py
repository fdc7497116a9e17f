"""Scripted LIBERO demos as one LeRobot v3.0 dataset in openpi's LIBERO layout (`image`, `wrist_image`,
`state`, `actions`, task; what the `priorvla_libero_*` configs read), from the waypoint experts
(`priorvla_jax.sim.libero.demos.generate`; its arguments are the flags). Successful episodes only,
resumable through `<root>.staging/`.

By default every episode starts from a fresh placement (LIBERO's own samplers, seeded per task and trial),
none of the 50 benchmark initial states evaluation runs, and the images are evaluation's (rendered at 256,
sent at 224). `--init-states benchmark --start-trial N --allow-eval-states` records from the benchmark
states instead; `--resolution 64 --image-size 64 --no-antialias` is a cheap CPU run whose images are not
evaluation's. A bad flag is one message (`--debug`: its traceback).

    python scripts/libero/demos.py --root data/libero_object_demos --suite libero_object --num-episodes 10
    python scripts/libero/demos.py --root data/libero_spatial_demos --suite libero_spatial --tasks 0 1 2 \
        --num-episodes 5 --workers 2

Train on it with e.g. `python train.py priorvla_libero_object --data.dataset.root data/libero_object_demos`
(docs/libero.md).
"""

from __future__ import annotations

if __name__ == "__main__":
    from priorvla_jax.errors import run_cli
    from priorvla_jax.sim.libero import demos

    run_cli(demos.generate, prog="libero/demos.py")
