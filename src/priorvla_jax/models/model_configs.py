"""Named model configurations (the registry the summary command and tests draw from)."""

from __future__ import annotations

from priorvla_jax.errors import UnknownNameError, unknown_name_message
from priorvla_jax.models.pi05 import Pi05Config

MODEL_CONFIGS: dict[str, Pi05Config] = {
    # openpi's default pi0.5: Gemma-2B VLM, Gemma-300M action expert, SigLIP So400m/14, 3 cameras at 224.
    "pi05": Pi05Config(),
    # openpi's LoRA variant (rank 16 on the VLM, 32 on the action expert).
    "pi05_lora": Pi05Config(paligemma_variant="gemma_2b_lora", action_expert_variant="gemma_300m_lora"),
    # The shape of the openpi tiny fixture: gemma "dummy" x2, SigLIP mu/14, vocab 1024, H 10, 48 tokens.
    "pi05_dummy": Pi05Config(
        paligemma_variant="dummy",
        action_expert_variant="dummy",
        siglip_variant="mu/14",
        vocab_size=1024,
        dtype="float32",
        action_horizon=10,
        max_token_len=48,
    ),
    # Ours for CPU work: 2-layer experts, 56x56 images (16 tokens per camera), 32 prompt tokens.
    "pi05_tiny": Pi05Config(
        paligemma_variant="tiny",
        action_expert_variant="tiny_expert",
        siglip_variant="mu/14",
        vocab_size=512,
        dtype="float32",
        action_horizon=10,
        max_token_len=32,
        image_resolution=(56, 56),
        remat="none",
    ),
    # The simulated-ALOHA base (pretrained on the CPU, shipped in pretrained/pi05_sim_base): 4-layer experts,
    # 112x112 images in 28-pixel patches (16 tokens per camera: the cost of 56x56 / 14, but the cube spans
    # ~4 pixels instead of ~2), H = 50 (pi0.5's), the small tokenizer; 84 prompt tokens hold pi0.5's
    # discrete-state prompt "Task: ..., State: <14 bins>;\nAction: " of either task for any state (<= 80).
    "pi05_sim": Pi05Config(
        paligemma_variant="sim",
        action_expert_variant="sim_expert",
        siglip_variant="sim/28",
        vocab_size=512,
        dtype="float32",
        action_horizon=50,
        max_token_len=84,
        image_resolution=(112, 112),
        remat="none",
    ),
    # The Meta-World base (pretrained on the CPU, shipped in pretrained/pi05_mw_base): the ALOHA base's
    # 4-layer experts, one 112x112 camera in 28-pixel patches (16 tokens; on validation seeds as good as
    # 16-pixel patches' 49 at the same steps, and a faster step: docs/metaworld.md), H = 16 (0.2 s at
    # Meta-World's 80 Hz; its experts finish in 30-160 steps), the Meta-World tokenizer (768 pieces), whose
    # "Task: ..., State: <4 bins>;\nAction: " of any of the 50 tasks' sentences for any state holds in 40
    # tokens (<= 39; the tiny tokenizer's needs 57).
    "pi05_mw": Pi05Config(
        paligemma_variant="sim",
        action_expert_variant="sim_expert",
        siglip_variant="sim/28",
        vocab_size=768,
        dtype="float32",
        action_horizon=16,
        max_token_len=40,
        camera_keys=("base_0_rgb",),
        image_resolution=(112, 112),
        remat="none",
    ),
}


def get_model_config(name: str) -> Pi05Config:
    if name not in MODEL_CONFIGS:
        raise UnknownNameError(unknown_name_message("model config", name, MODEL_CONFIGS))
    return MODEL_CONFIGS[name]
