"""Parameter counts from `jax.eval_shape` (nothing is allocated).

    python -m priorvla_jax.summary --config pi05                 # pi0.5 per top-level group
    python -m priorvla_jax.summary --config pi05 --variant priorvla  # one variant, per reporting group
    python -m priorvla_jax.summary --config pi05 --all-variants  # total / trainable of every variant
    python -m priorvla_jax.summary --config priorvla_mw          # a training config: its model, per group
"""

from __future__ import annotations

import collections
import math

from priorvla_jax.errors import UnknownNameError, UserError
from priorvla_jax.models import model_configs, param_labels, pi05, specs, tree_paths, variants


def top_level_group(path: str) -> str:
    """'PaliGemma/img/...' -> vision; LLM leaves -> 'llm expert i'; the rest -> projections."""
    parts = path.split("/")
    if parts[:2] == ["PaliGemma", "img"]:
        return "vision (PaliGemma/img)"
    if parts[:2] == ["PaliGemma", "llm"]:
        for part in parts[2:]:
            m = pi05.EXPERT_SUFFIX.search(part)
            if m:
                return f"llm expert {m.group(1)} (suffix _{m.group(1)})"
        return "llm expert 0 (VLM, incl. embedder)"
    return "projections (top level)"


def summarize(param_shapes) -> dict[str, int]:
    counts: dict[str, int] = collections.Counter()
    for path, leaf in tree_paths.flatten(param_shapes).items():
        counts[top_level_group(path)] += math.prod(leaf.shape)
    return dict(sorted(counts.items()))


def variant_counts(name: str, base: pi05.Pi05Config) -> tuple[dict[param_labels.Label, int], int, int]:
    return spec_counts(variants.get_variant(name, base))


def spec_counts(spec) -> tuple[dict[param_labels.Label, int], int, int]:
    shapes = specs.build_model(spec).param_shapes()
    by_label = param_labels.count_by(spec, shapes)
    total = sum(by_label.values())
    trainable = sum(n for label, n in by_label.items() if label.optimizer != "frozen")
    return by_label, total, trainable


def main(config: str = "pi05", variant: str | None = None, all_variants: bool = False) -> None:
    """Prints parameter counts for a named base model config.

    Args:
        config: a registered base (pi0.5) model config (pi05, pi05_mw, ...), or a training config
            (`python train.py --help` lists them): its model, per reporting group.
        variant: a model variant (PriorVLA, an ablation or a pi0.5 baseline): counts per reporting group.
        all_variants: one line per variant with total and trainable parameters.
    """
    from priorvla_jax.errors import unknown_name_message
    from priorvla_jax.training.configs import base as train_configs

    if config not in model_configs.MODEL_CONFIGS and config in train_configs.names():
        if variant is not None or all_variants:
            raise SummaryUsageError(f"{config!r} is a training config, whose model is one variant; --variant and "
                                    f"--all-variants take a model config: {sorted(model_configs.MODEL_CONFIGS)}")
        _print_counts(f"training config: {config}", *spec_counts(train_configs.get_config(config).model))
        return
    if config not in model_configs.MODEL_CONFIGS:
        raise UnknownNameError(
            unknown_name_message("model config", config, model_configs.MODEL_CONFIGS) +
            "; or a training config (python train.py --help lists them)")
    base = model_configs.get_model_config(config)
    print(f"model config: {config}")
    if all_variants:
        _, _, full_ft = variant_counts("pi05_full", base)
        print(f"  {'variant':<24} {'total':>15} {'trainable':>15} {'vs full FT':>10}")
        for name in variants.VARIANTS:
            _, total, trainable = variant_counts(name, base)
            print(f"  {name:<24} {total:>15,} {trainable:>15,} {trainable / full_ft:>9.1%}")
        return
    if variant is not None:
        counts = variant_counts(variant, base)  # an unknown variant fails here, with the closest names
        _print_counts(f"variant: {variant} ({variants.VARIANTS[variant][0]})", *counts)
        return
    counts = summarize(pi05.Pi05(base).param_shapes())
    width = max(len(k) for k in counts)
    for group, n in counts.items():
        print(f"  {group:<{width}}  {n:>15,}")
    print(f"  {'total':<{width}}  {sum(counts.values()):>15,}")


class SummaryUsageError(UserError, ValueError):
    """Flags that do not go together."""


def _print_counts(title: str, by_label: dict, total: int, trainable: int) -> None:
    print(title)
    for label, n in sorted(by_label.items(), key=lambda kv: kv[0].report):
        print(f"  {label.report:<24} {label.optimizer:<15} {n:>15,}")
    print(f"params total: {total}")
    print(f"params trainable: {trainable}")


if __name__ == "__main__":
    from priorvla_jax.errors import run_cli

    run_cli(main, prog="python -m priorvla_jax.summary")
