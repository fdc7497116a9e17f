"""Serve a trained policy to robots over openpi's websocket protocol (docs/serving.md).

    python serve_policy.py --config priorvla_tiny --checkpoint checkpoints/priorvla_tiny/run/199
"""

import sys

from priorvla_jax.serving.cli import main

if __name__ == "__main__":
    from priorvla_jax.training.host_memory import reexec_with_huge_pages

    reexec_with_huge_pages()

    sys.exit(main())
