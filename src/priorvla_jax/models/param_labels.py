"""Which parameters train, in which optimiser group, and how they are reported.

`param_labels(spec, params)` is a pure function of a model spec (a PriorVLA config or a pi0.5 fine-tuning
spec) and a parameter tree (arrays or ShapeDtypeStructs). Every leaf gets a `Label`:

- `optimizer`: `frozen` (no gradient, no optimiser state), `scene_queries`, `motor_queries`,
  `action_queries` (each with its own learning-rate multiplier, `OptimizerConfig.lr_multipliers`) or `trainable` (x1.0);
- `report`: `vision`, `vlm`, `prior_expert`, `prior_projections`, `adaptation_expert`,
  `adaptation_projections`, `scene_queries`, `motor_queries`, `action_queries`, `action_expert`,
  `projections`, `lora`.

The optimiser (training) and the summary command both read these labels.
"""

from __future__ import annotations

from collections.abc import Mapping
import dataclasses
import math
from typing import Literal, NamedTuple, Union

from priorvla_jax.models import checkpoint
from priorvla_jax.models import pi05
from priorvla_jax.models import priorvla

OPTIMIZER_GROUPS = ("frozen", "scene_queries", "motor_queries", "action_queries", "trainable")


class Label(NamedTuple):
    optimizer: str
    report: str


@dataclasses.dataclass(frozen=True)
class Pi05FinetuneSpec:
    """The pi0.5 baselines: full fine-tuning, or openpi's LoRA recipe (LoRA on the LLM einsums of both
    experts, the rest of the LLM frozen, SigLIP and the projections trainable)."""

    base: pi05.Pi05Config = pi05.Pi05Config()  # the pi0.5 model
    mode: Literal["full", "lora"] = "full"  # full fine-tune, or LoRA (needs the "_lora" gemma variants)

    def __post_init__(self):
        has_lora = bool(self.base.vlm.lora_configs or self.base.action_expert.lora_configs)
        if (self.mode == "lora") != has_lora:
            raise ValueError(
                f"mode={self.mode!r} needs {'LoRA' if self.mode == 'lora' else 'no LoRA'} gemma variants, got "
                f"{self.base.paligemma_variant!r} / {self.base.action_expert_variant!r}"
            )


ModelSpec = Union[priorvla.PriorVLAConfig, Pi05FinetuneSpec]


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
            return Label("trainable", "vision")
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
    return checkpoint.unflatten({p: label_path(spec, p) for p in checkpoint.flatten(params)})


def optimizer_groups(spec: ModelSpec, params: Mapping) -> dict:
    """A tree shaped like `params` with the optimiser-group name per leaf (for optax.multi_transform)."""
    return checkpoint.unflatten({p: label_path(spec, p).optimizer for p in checkpoint.flatten(params)})


def count_by(spec: ModelSpec, params: Mapping) -> dict[Label, int]:
    counts: dict[Label, int] = {}
    for p, leaf in checkpoint.flatten(params).items():
        label = label_path(spec, p)
        counts[label] = counts.get(label, 0) + math.prod(leaf.shape)
    return counts


def trainable_count(spec: ModelSpec, params: Mapping) -> int:
    return sum(n for label, n in count_by(spec, params).items() if label.optimizer != "frozen")


def build_model(spec: ModelSpec):
    """The model object for a spec: PriorVLA or pi0.5."""
    if isinstance(spec, priorvla.PriorVLAConfig):
        return priorvla.PriorVLA(spec)
    return pi05.Pi05(spec.base)
