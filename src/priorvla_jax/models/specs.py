"""Model specs: what a training run builds. A PriorVLA config (or an ablation), or a pi0.5 fine-tuning spec.

`build_model(spec)` gives the model object; `param_labels` says which of its parameters train.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from priorvla_jax.models import pi05, priorvla


@dataclasses.dataclass(frozen=True)
class Pi05FinetuneSpec:
    """The pi0.5 baselines: full fine-tuning, or openpi's LoRA recipe (LoRA on the LLM einsums of both
    experts, the rest of the LLM frozen, SigLIP and the projections trainable)."""

    base: pi05.Pi05Config = pi05.Pi05Config()  # the pi0.5 model
    mode: Literal["full", "lora"] = "full"  # full fine-tune, or LoRA (needs the "_lora" gemma variants)
    # Train SigLIP (False: frozen, e.g. the ALOHA base, whose encoder comes from the vision stage).
    trainable_vision: bool = True

    def __post_init__(self):
        has_lora = bool(self.base.vlm.lora_configs or self.base.action_expert.lora_configs)
        if (self.mode == "lora") != has_lora:
            raise ValueError(
                f"mode={self.mode!r} needs {'LoRA' if self.mode == 'lora' else 'no LoRA'} gemma variants, got "
                f"{self.base.paligemma_variant!r} / {self.base.action_expert_variant!r}"
            )


ModelSpec = priorvla.PriorVLAConfig | Pi05FinetuneSpec


def build_model(spec: ModelSpec):
    """The model object for a spec: PriorVLA or pi0.5."""
    if isinstance(spec, priorvla.PriorVLAConfig):
        return priorvla.PriorVLA(spec)
    return pi05.Pi05(spec.base)
