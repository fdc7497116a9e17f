"""Named model variants: PriorVLA, its ablations (paper Table 4 / Table 11) and the pi0.5 baselines.

Each variant is a function of a base pi0.5 config, so every variant exists at full size and on tiny CPU
configs alike. The trainable sets (docs/architecture.md, "Parameters") follow from the spec through `param_labels`.
"""

from __future__ import annotations

from collections.abc import Callable
import dataclasses

from priorvla_jax.errors import UnknownNameError, unknown_name_message
from priorvla_jax.models.pi05 import Pi05Config
from priorvla_jax.models.priorvla import PriorVLAConfig
from priorvla_jax.models.specs import ModelSpec, Pi05FinetuneSpec


def _with_lora(base: Pi05Config) -> Pi05Config:
    return dataclasses.replace(
        base,
        paligemma_variant=base.paligemma_variant + "_lora",
        action_expert_variant=base.action_expert_variant + "_lora",
    )


VARIANTS: dict[str, tuple[str, Callable[[Pi05Config], ModelSpec]]] = {
    "priorvla": ("PriorVLA: AE + projections, SQ/MQ/AQ, SigLIP trained", lambda b: PriorVLAConfig(base=b)),
    "priorvla_no_pe": (
        "w/o PE: no Prior Expert, no Motor Queries",
        lambda b: PriorVLAConfig(base=b, prior_expert="none", n_mq=0),
    ),
    "priorvla_random_pe": ("Random PE: each PE leaf re-drawn N(mean, std^2) of the pretrained leaf, frozen", lambda b: PriorVLAConfig(base=b, prior_expert="random")),
    "priorvla_trainable_pe": ("Trainable PE: + PE and its projections", lambda b: PriorVLAConfig(base=b, trainable_prior_expert=True)),
    "priorvla_no_sq": ("w/o SQ", lambda b: PriorVLAConfig(base=b, n_sq=0)),
    "priorvla_no_mq": ("w/o MQ (nothing reads the PE: it is not run)", lambda b: PriorVLAConfig(base=b, n_mq=0)),
    "priorvla_no_aq": ("w/o AQ", lambda b: PriorVLAConfig(base=b, n_aq=0)),
    "priorvla_no_queries": ("w/o all queries", lambda b: PriorVLAConfig(base=b, n_sq=0, n_mq=0, n_aq=0)),
    "priorvla_frozen_vit": ("Frozen ViT: SigLIP frozen", lambda b: PriorVLAConfig(base=b, trainable_vision=False)),
    "pi05_full": ("pi0.5 full fine-tune (baseline)", lambda b: Pi05FinetuneSpec(base=b, mode="full")),
    "pi05_lora": ("pi0.5 LoRA (openpi: rank 16 VLM, 32 expert; LLM frozen)", lambda b: Pi05FinetuneSpec(base=_with_lora(b), mode="lora")),
}


def get_variant(name: str, base: Pi05Config) -> ModelSpec:
    if name not in VARIANTS:
        raise UnknownNameError(unknown_name_message("model variant", name, VARIANTS))
    return VARIANTS[name][1](base)
