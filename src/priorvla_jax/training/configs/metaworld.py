"""Meta-World (sim/metaworld/): the CPU-scale pretrain-then-adapt benchmark on held-out tasks.

`pi05_mw_base`: pi0.5 ("pi05_mw") trained from scratch on scripted demos of the base's ML45 train tasks
(sim/metaworld/tasks.BASE_TASKS) in Easy and Hard train-pool scenes (scripts/pretrain_mw_base.py); the
result ships in pretrained/pi05_mw_base/ (params/, assets/metaworld/norm_stats.json, made.json).

    python scripts/pretrain_mw_base.py          # demos, norm stats, pretraining, export (one run)
"""

from __future__ import annotations

from priorvla_jax.data.data_config import DataConfig, LoaderConfig
from priorvla_jax.data.lerobot_source import DatasetSpec
from priorvla_jax.data.tokenizer import METAWORLD_TOKENIZER_PATH
from priorvla_jax.training.configs.base import OptimizerConfig, TrainConfig, model_base, register, spec

MW_BASE = model_base("pi05_mw")
MW_BASE_DIR = "pretrained/pi05_mw_base"
MW_PRETRAIN_DATA = "data/metaworld_base"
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
# what places the goals: the ALOHA base learnt to ignore the image under crops, docs/sim.md).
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


def mw_base() -> TrainConfig:
    return TrainConfig(
        name="pi05_mw_base",
        model=spec("pi05_full", MW_BASE),
        data=_MW_DATA,
        loader=LoaderConfig(global_batch_size=32, **_MW_LOADER),
        optimizer=OptimizerConfig(peak_lr=5e-4, decay_lr=2e-5, warmup_steps=300, decay_steps=12000, weight_decay=1e-4),
        # One annealed cosine that, with the demos, fits the 90-minute budget of a fresh clone on 2 idle cores
        # (~0.33 s a step at batch 32 with the data pipeline; docs/metaworld.md).
        num_train_steps=12000,
        ema_decay=0.999,
        log_interval=100,
        save_interval=500,
        keep_period=None,
    )


register(mw_base())
