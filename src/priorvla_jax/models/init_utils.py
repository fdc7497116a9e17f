"""Non-degenerate parameters for tests and tiny experiments.

openpi initialises several parameters to constants (adaRMS modulation kernels and the SigLIP head to zero,
norm scales to 0 or 1, biases to 0), so a fresh model has zero gates and identical image tokens: gradient
and mask tests on it could pass vacuously. `nondegenerate` redraws every constant leaf the way the openpi
fixture was made (DESIGN.md §1): kernels N(0, 1/fan_in), biases N(0, 0.05^2), scales c + N(0, 0.1^2).
"""

from __future__ import annotations

import numpy as np

from priorvla_jax.models import checkpoint


def nondegenerate(params, seed: int):
    """Returns a copy of `params` (numpy leaves) with every constant leaf redrawn from `seed`."""
    rng = np.random.default_rng([seed, 2024])
    out = {}
    for path, x in sorted(checkpoint.flatten(params).items()):
        x = np.asarray(x)
        flat = x.reshape(-1)
        if x.size > 1 and np.any(flat != flat[0]):
            out[path] = x
            continue
        name = path.split("/")[-1]
        noise = rng.standard_normal(x.shape)
        if name == "kernel" and x.ndim >= 2:
            new = noise / np.sqrt(x.shape[-2])
        elif name == "bias":
            new = 0.05 * noise
        else:  # scales (LayerNorm 1, Gemma RMSNorm 0) and anything else constant
            new = x.astype(np.float64) + 0.1 * noise
        out[path] = new.astype(x.dtype)
    return checkpoint.unflatten(out)
