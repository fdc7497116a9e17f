"""Simulated ALOHA (sim/aloha/): the project's own pretrain-then-adapt benchmark, small enough for the CPU.

1. `pi05_sim_base`: pi0.5 ("pi05_sim", 1.55M parameters) trained from scratch on Hard train-pool demos of
   both tasks (scripts/aloha/pretrain_base.py); the result ships in pretrained/pi05_sim_base/ (params/ and
   assets/trossen/norm_stats.json).
2. `<variant>_sim`: adapts that base on a few Easy demos (the ALOHA grid, `scripts/grid.py --benchmark aloha`,
   adapts it with `priorvla_sim` and the others); the base's norm stats are reused, as a frozen Prior Expert
   expects the normalisation it was trained with.

    python scripts/aloha/pretrain_base.py                   # pi05_sim_base
    python train.py priorvla_sim --exp-name run1          # PriorVLA on the Easy demos
    python train.py priorvla_no_sq_sim --exp-name run1    # an ablation on the same demos

Configs: pi05_sim_base, and one per model variant (`<variant>_sim`, listed in `SIM_CONFIGS`), at most 8
queries per group. The config names (and this module's SIM_* constants) keep "sim": the shipped base's
made.json and the committed grid cells record the names.
"""

from __future__ import annotations

import dataclasses

from priorvla_jax.data.data_config import DataConfig, LoaderConfig
from priorvla_jax.data.lerobot_source import DatasetSpec
from priorvla_jax.data.tokenizer import TINY_TOKENIZER_PATH
from priorvla_jax.training.configs.base import (
    OptimizerConfig,
    TrainConfig,
    WeightsConfig,
    capped_queries,
    check_one_per_variant,
    model_base,
    register,
    spec,
    variant_of,
)

SIM_BASE = model_base("pi05_sim")
SIM_BASE_DIR = "pretrained/pi05_sim_base"
SIM_PRETRAIN_DATA = "data/aloha_sim_hard_train"
SIM_ADAPT_DATA = "data/aloha_sim_easy_adapt"
# Demos and evaluation render the cameras at this size (the model's own); the policy transform would resize
# them the same way in training and serving, so the model's resolution can change without re-simulating.
SIM_DEMO_SIZE = (112, 112)
SIM_DEMO_NOISE = 0.01  # rad, arm-joint noise on the executed commands of the pretraining demos
# rad, the arm-joint noise in the demos' free-motion windows (sim/aloha/experts.py NOISE_WINDOWS); 0 = none.
SIM_DEMO_WINDOW_NOISE = 0.03
# Actions executed per query (of H = 50) in the ALOHA evaluation, chosen on train-pool validation seeds
# (docs/aloha.md), never on the evaluation seeds.
SIM_EXECUTE_STEPS = 25
# The ALOHA cameras are fixed and the cube spans a few pixels of the top view: pi0.5's random crop shifts it by
# up to 5% of the image (a third of its placement range), which helped teach the base to steer by the joint
# state instead of the image (docs/aloha.md, t=0 test). Colour jitter stays on for the Hard appearances.
# One loader thread: two threads or processes were within the noise of it on 2 cores (docs/training.md).
_SIM_LOADER = dict(augment=True, augment_geometric=False, num_workers=1)
_SIM_DATA = DataConfig(
    dataset=DatasetSpec(root=SIM_PRETRAIN_DATA),
    assets_dir="assets/pi05_sim_base",  # the pretraining set's own stats; they ship with the base
    policy="aloha",
    policy_options=(("adapt_to_pi", False),),  # the simulated ALOHA's joints are already in pi0's convention
    action_horizon=SIM_BASE.action_horizon,
    tokenizer_path=str(TINY_TOKENIZER_PATH),
    max_token_len=SIM_BASE.max_token_len,
    discrete_state_input=True,  # pi0.5's way of taking the 14-D joint state: its bins in the prompt
    image_size=SIM_BASE.image_resolution,  # demos are rendered at SIM_DEMO_SIZE and resized to this
)

SIM_CONFIGS = (
    "priorvla_sim",
    "priorvla_no_pe_sim",
    "priorvla_random_pe_sim",
    "priorvla_trainable_pe_sim",
    "priorvla_no_sq_sim",
    "priorvla_no_mq_sim",
    "priorvla_no_aq_sim",
    "priorvla_no_queries_sim",
    "priorvla_frozen_vit_sim",
    "pi05_full_sim",
    "pi05_lora_sim",
)
check_one_per_variant(SIM_CONFIGS, "_sim")


def sim_base() -> TrainConfig:
    return TrainConfig(
        name="pi05_sim_base",
        # SigLIP comes from the vision stage (it stands in for SigLIP's web-scale pretraining) and stays
        # frozen: trained on with the rest from random init, it lost what the stage taught it (a linear
        # probe of its cam_high tokens for the cube's xy: validation R^2 0.95 -> 0.3 after 3000 steps;
        # docs/aloha.md).
        model=dataclasses.replace(spec("pi05_full", SIM_BASE), trainable_vision=False),
        data=_SIM_DATA,
        # Every episode starts from the same joints, so only the images tell where the cube is until the arm
        # has moved; sampled uniformly, those frames are a few % of the data and the base learnt to follow
        # the state, blind (t = 0 vision correlation ~0; docs/aloha.md). The first 60 frames of each episode
        # appear 4x per epoch (41% of the samples).
        loader=LoaderConfig(global_batch_size=32, early_frames=60, early_frame_repeat=4, **_SIM_LOADER),
        optimizer=OptimizerConfig(peak_lr=5e-4, decay_lr=2e-5, warmup_steps=500, decay_steps=4500, weight_decay=1e-4),
        # One annealed cosine that fits a session of this 2-core CPU (~1 h); a 20k-step cosine at the same peak
        # stayed at 0-2 of 10 validation episodes from step 5250 to 10,500 (docs/aloha.md, recipe v9).
        num_train_steps=4500,
        ema_decay=0.999,
        log_interval=50,
        save_interval=250,
        keep_period=None,
        cpu_fast_step=True,  # the Meta-World configs' reason (configs/base.py)
    )


def sim_adapt(name: str) -> TrainConfig:
    """The variant the name starts with, adapting the shipped ALOHA base on the Easy demos."""
    return TrainConfig(
        name=name,
        model=capped_queries(spec(variant_of(name, "_sim"), SIM_BASE), 8),
        data=dataclasses.replace(_SIM_DATA, dataset=DatasetSpec(root=SIM_ADAPT_DATA), base_checkpoint_dir=SIM_BASE_DIR),
        loader=LoaderConfig(global_batch_size=16, **_SIM_LOADER),
        optimizer=OptimizerConfig(peak_lr=2e-4, decay_lr=2e-5, warmup_steps=50, decay_steps=600, weight_decay=1e-4),
        weights=WeightsConfig("openpi", f"{SIM_BASE_DIR}/params"),
        num_train_steps=600,
        ema_decay=0.99,
        log_interval=25,
        save_interval=200,
        keep_period=None,
        cpu_fast_step=True,  # the Meta-World configs' reason (configs/base.py)
    )


register(sim_base())
for _name in SIM_CONFIGS:
    register(sim_adapt(_name))
