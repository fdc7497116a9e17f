"""The paper's optimiser (Appendix B; docs/training.md) over the trainable parameters only.

AdamW (b1 0.9, b2 0.95, eps 1e-8, weight decay 1e-10) after one global-norm clip over all trainable
parameters together; the learning rate follows openpi's warmup-cosine schedule (starting at
peak / (warmup + 1)); per-group multipliers scale the optimiser's *update* (a multiplier on the gradient
would cancel in Adam's normalisation). Frozen parameters are not in the optimised tree at all.
"""

from __future__ import annotations

from collections.abc import Mapping

import jax
import optax

from priorvla_jax.training.config import OptimizerConfig


def lr_schedule(config: OptimizerConfig) -> optax.Schedule:
    return optax.warmup_cosine_decay_schedule(
        init_value=config.peak_lr / (config.warmup_steps + 1),
        peak_value=config.peak_lr,
        warmup_steps=config.warmup_steps,
        decay_steps=config.decay_steps,
        end_value=config.decay_lr,
    )


def scale_by_group(group_of_leaf, multipliers: Mapping[str, float]) -> optax.GradientTransformation:
    """Multiplies each leaf's update by its group's multiplier. group_of_leaf: a tree of group names."""
    missing = {g for g in jax.tree.leaves(group_of_leaf)} - set(multipliers)
    if missing:
        raise ValueError(f"no learning-rate multiplier for optimiser groups {sorted(missing)}; have {sorted(multipliers)}")
    return optax.multi_transform({g: optax.scale(float(m)) for g, m in multipliers.items()}, group_of_leaf)


def make_optimizer(
    config: OptimizerConfig, group_of_leaf, *, learning_rate: optax.ScalarOrSchedule | None = None
) -> optax.GradientTransformation:
    """group_of_leaf: tree (shaped like the trainable parameters) of optimiser-group names."""
    return optax.chain(
        optax.clip_by_global_norm(config.clip_gradient_norm),
        optax.adamw(
            learning_rate=lr_schedule(config) if learning_rate is None else learning_rate,
            b1=config.b1,
            b2=config.b2,
            eps=config.eps,
            weight_decay=config.weight_decay,
        ),
        scale_by_group(group_of_leaf, dict(config.lr_multipliers)),
    )
