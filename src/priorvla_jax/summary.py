"""Parameter counts of a named model config, from `jax.eval_shape` (nothing is allocated).

    python -m priorvla_jax.summary pi05
"""

from __future__ import annotations

import collections
import math
import re

import tyro

from priorvla_jax.models import checkpoint
from priorvla_jax.models import configs
from priorvla_jax.models import pi05

_EXPERT_SUFFIX = re.compile(r"_(\d+)$")


def top_level_group(path: str) -> str:
    """'PaliGemma/img/...' -> 'vision (SigLIP)'; LLM leaves -> 'llm expert i'; the rest -> 'projections'."""
    parts = path.split("/")
    if parts[:2] == ["PaliGemma", "img"]:
        return "vision (PaliGemma/img)"
    if parts[:2] == ["PaliGemma", "llm"]:
        for part in parts[2:]:
            m = _EXPERT_SUFFIX.search(part)
            if m:
                return f"llm expert {m.group(1)} (suffix _{m.group(1)})"
        return "llm expert 0 (VLM, incl. embedder)"
    return "projections (top level)"


def summarize(param_shapes) -> dict[str, int]:
    counts: dict[str, int] = collections.Counter()
    for path, leaf in checkpoint.flatten(param_shapes).items():
        counts[top_level_group(path)] += math.prod(leaf.shape)
    return dict(sorted(counts.items()))


def main(config: str = "pi05") -> None:
    """Prints parameter counts per top-level group and in total for a named model config.

    Args:
        config: one of the registered model configs.
    """
    model = pi05.Pi05(configs.get_model_config(config))
    counts = summarize(model.param_shapes())
    width = max(len(k) for k in counts)
    print(f"model config: {config}")
    for group, n in counts.items():
        print(f"  {group:<{width}}  {n:>15,}")
    print(f"  {'total':<{width}}  {sum(counts.values()):>15,}")


if __name__ == "__main__":
    tyro.cli(main)
