"""Which parameters train, in which optimiser group, and how they are reported.

`param_labels(spec, params)` is a pure function of a model spec (a PriorVLA config or a pi0.5 fine-tuning
spec) and a parameter tree (arrays or ShapeDtypeStructs). Every leaf gets a `Label`:

- `optimizer`: `frozen` (no gradient, no optimiser state), `scene_queries`, `motor_queries`,
  `action_queries` (each with its own learning-rate multiplier, `OptimizerConfig.lr_multipliers`) or `trainable` (x1.0);
- `report`: `vision`, `vlm`, `prior_expert`, `prior_projections`, `adaptation_expert`,
  `adaptation_projections`, `scene_queries`, `motor_queries`, `action_queries`, `action_expert`,
  `projections`, `lora`, `embedder` (PriorVLA's `trainable_embedder` diagnostic only).

The optimiser (training) and the summary command both read these labels.
"""

from __future__ import annotations

from collections.abc import Mapping
import math
from typing import NamedTuple

from priorvla_jax.models import pi05, priorvla, tree_paths
from priorvla_jax.models.specs import ModelSpec, Pi05FinetuneSpec

OPTIMIZER_GROUPS = ("frozen", "scene_queries", "motor_queries", "action_queries", "trainable")


class Label(NamedTuple):
    optimizer: str
    report: str




_expert_of = pi05.llm_expert_of


def _projection_expert(name: str) -> int:
    m = pi05.EXPERT_SUFFIX.search(name)
    return int(m.group(1)) if m else 1


def label_path(spec: ModelSpec, path: str) -> Label:
    parts = path.split("/")
    top = parts[0]
    is_img = parts[:2] == ["PaliGemma", "img"]
    is_llm = parts[:2] == ["PaliGemma", "llm"]
    if isinstance(spec, Pi05FinetuneSpec):
        if is_img:
            return Label("trainable" if spec.trainable_vision else "frozen", "vision")
        if is_llm:
            if spec.mode == "lora":
                return Label("trainable", "lora") if pi05.LORA_LEAF.search(parts[-1]) else Label(
                    "frozen", "vlm" if _expert_of(path) == 0 else "action_expert"
                )
            return Label("trainable", "vlm" if _expert_of(path) == 0 else "action_expert")
        if top in pi05.ACTION_PROJECTIONS:
            return Label("trainable", "projections")
        raise KeyError(f"parameter {path!r} is not part of pi0.5")

    # PriorVLA.
    pe_opt = "trainable" if spec.trainable_prior_expert else "frozen"
    if is_img:
        return Label("trainable" if spec.trainable_vision else "frozen", "vision")
    if is_llm:
        if parts[2] == "embedder" and spec.trainable_embedder:
            return Label("trainable", "embedder")
        expert = _expert_of(path)
        if expert == priorvla.VLM:
            return Label("frozen", "vlm")
        if expert == priorvla.PE:
            return Label(pe_opt, "prior_expert")
        if expert == priorvla.AE:
            return Label("trainable", "adaptation_expert")
    if top in ("scene_queries", "motor_queries", "action_queries"):
        return Label(top, top)
    base_name = pi05.EXPERT_SUFFIX.sub("", top)
    if base_name in pi05.ACTION_PROJECTIONS:
        expert = _projection_expert(top)
        if expert == priorvla.PE:
            return Label(pe_opt, "prior_projections")
        if expert == priorvla.AE:
            return Label("trainable", "adaptation_projections")
    raise KeyError(f"parameter {path!r} is not part of PriorVLA")


def param_labels(spec: ModelSpec, params: Mapping) -> dict:
    """A tree shaped like `params` with a `Label` per leaf."""
    return tree_paths.unflatten({p: label_path(spec, p) for p in tree_paths.flatten(params)})


def optimizer_groups(spec: ModelSpec, params: Mapping) -> dict:
    """A tree shaped like `params` with the optimiser-group name per leaf (for optax.multi_transform)."""
    return tree_paths.unflatten({p: label_path(spec, p).optimizer for p in tree_paths.flatten(params)})


def count_by(spec: ModelSpec, params: Mapping) -> dict[Label, int]:
    counts: dict[Label, int] = {}
    for p, leaf in tree_paths.flatten(params).items():
        label = label_path(spec, p)
        counts[label] = counts.get(label, 0) + math.prod(leaf.shape)
    return counts


def trainable_count(spec: ModelSpec, params: Mapping) -> int:
    return sum(n for label, n in count_by(spec, params).items() if label.optimizer != "frozen")
