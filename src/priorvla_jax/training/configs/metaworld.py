"""Meta-World (sim/metaworld/): the CPU-scale pretrain-then-adapt benchmark on held-out tasks.

`pi05_mw_base`: pi0.5 ("pi05_mw") trained from scratch on scripted demos of the base's ML45 train tasks
(sim/metaworld/tasks.BASE_TASKS) in Easy and Hard train-pool scenes (scripts/metaworld/pretrain_base.py); the
result ships in pretrained/pi05_mw_base/ (params/, assets/metaworld/norm_stats.json, made.json).
`<variant>_mw` (one per model variant, listed in `MW_CONFIGS`): adapts that base on Easy demos of the ML45
held-out test tasks (sim/metaworld/tasks.ml45_split()["test"]), all of them in one run with a prompt per task;
the base's norm stats are reused, as a frozen Prior Expert expects the normalisation it was trained with.

    python scripts/metaworld/pretrain_base.py          # demos, norm stats, pretraining, export (one run)
    python scripts/quickstart.py                # priorvla_mw on 5 demos per held-out task, evaluated
    python scripts/grid.py             # the grid: every method x regime (docs/grid.md)
"""

from __future__ import annotations

import dataclasses

from priorvla_jax.data.data_config import DataConfig, LoaderConfig
from priorvla_jax.data.lerobot_source import DatasetSpec
from priorvla_jax.data.tokenizer import METAWORLD_TOKENIZER_PATH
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

MW_BASE = model_base("pi05_mw")
MW_BASE_DIR = "pretrained/pi05_mw_base"
MW_PRETRAIN_DATA = "data/metaworld_base"
MW_ADAPT_DATA = "data/metaworld_heldout_easy"  # Easy demos of the held-out tasks (scripts/quickstart.py)
# Demos and evaluation render the camera at this size (the model's own).
MW_DEMO_SIZE = (112, 112)
MW_CAMERAS = ("corner",)  # the env's cameras the base sees (the policy's base camera first)
# Std of the Gaussian noise on the demos' executed hand motion (DART-style; the labels are the expert's).
MW_DEMO_NOISE = 0.1
MW_DEMO_MODES = ("easy", "hard")  # each with MW_DEMOS_PER_MODE successes per task (Hard: the train pool)
MW_DEMOS_PER_MODE = 15
# Actions executed per query (of H = 16) in evaluation, chosen on train-pool validation seeds.
MW_EXECUTE_STEPS = 4

# One loader thread; colour jitter for the Hard appearances; no random crop (the fixed camera's geometry is
# what places the goals: the ALOHA base learnt to ignore the image under crops, docs/aloha.md).
_MW_LOADER = dict(augment=True, augment_geometric=False, num_workers=1)
_MW_DATA = DataConfig(
    dataset=DatasetSpec(root=MW_PRETRAIN_DATA),
    assets_dir="assets/pi05_mw_base",  # the pretraining set's own stats; they ship with the base
    policy="metaworld",
    action_horizon=MW_BASE.action_horizon,
    tokenizer_path=str(METAWORLD_TOKENIZER_PATH),
    max_token_len=MW_BASE.max_token_len,
    discrete_state_input=True,
    image_size=MW_BASE.image_resolution,
)

MW_CONFIGS = (
    "priorvla_mw",
    "priorvla_no_pe_mw",
    "priorvla_random_pe_mw",
    "priorvla_trainable_pe_mw",
    "priorvla_no_sq_mw",
    "priorvla_no_mq_mw",
    "priorvla_no_aq_mw",
    "priorvla_no_queries_mw",
    "priorvla_frozen_vit_mw",
    "pi05_full_mw",
    "pi05_lora_mw",
)
check_one_per_variant(MW_CONFIGS, "_mw")
# Adaptation steps of every `<variant>_mw` config (the cosine decays over them) and of every regime of the
# benchmark (grid.py), the same for every method. Chosen on validation seeds by a rule fixed before
# the runs (docs/grid.md): 3000 steps beat 1500 for the headline pair on the 10-demo regime.
MW_ADAPT_STEPS = 3000


def mw_base() -> TrainConfig:
    return TrainConfig(
        name="pi05_mw_base",
        model=spec("pi05_full", MW_BASE),
        data=_MW_DATA,
        loader=LoaderConfig(global_batch_size=32, **_MW_LOADER),
        optimizer=OptimizerConfig(peak_lr=5e-4, decay_lr=2e-5, warmup_steps=300, decay_steps=10000, weight_decay=1e-4),
        # One annealed cosine over 7.8 epochs of the 20 tasks' demos (41k frames; the 22-task base had 12,000
        # steps over 50k, 7.7 epochs). Training measured 87 minutes (v4, 28-pixel patches) and 105 (v3, 16)
        # on a machine ~1.6x slower than the one that timed v2's 12,000 steps in 70 (docs/metaworld.md).
        num_train_steps=10000,
        ema_decay=0.999,
        log_interval=100,
        save_interval=500,
        keep_period=None,
        cpu_fast_step=True,  # ~1.3x faster train step on the CPU (configs/base.py, docs/training.md)
    )


def mw_adapt(name: str) -> TrainConfig:
    """The variant the name starts with, adapting the shipped Meta-World base on Easy held-out-task demos."""
    return TrainConfig(
        name=name,
        model=capped_queries(spec(variant_of(name, "_mw"), MW_BASE), 8),
        data=dataclasses.replace(_MW_DATA, dataset=DatasetSpec(root=MW_ADAPT_DATA), base_checkpoint_dir=MW_BASE_DIR),
        loader=LoaderConfig(global_batch_size=32, **_MW_LOADER),
        optimizer=OptimizerConfig(peak_lr=2e-4, decay_lr=2e-5, warmup_steps=100, decay_steps=MW_ADAPT_STEPS,
                                  weight_decay=1e-4),
        weights=WeightsConfig("openpi", f"{MW_BASE_DIR}/params"),
        num_train_steps=MW_ADAPT_STEPS,
        ema_decay=0.99,
        log_interval=50,
        save_interval=250,
        keep_period=None,
        cpu_fast_step=True,  # ~1.3x faster train step on the CPU (configs/base.py, docs/training.md)
    )


register(mw_base())
for _name in MW_CONFIGS:
    register(mw_adapt(_name))
