"""Training configurations: frozen dataclasses and the registry of named configs (paper Appendix B,
DESIGN.md §4).

    python train.py <name> --exp-name X [--field.subfield value ...]
"""

from __future__ import annotations

import dataclasses
import difflib
from typing import Literal

from priorvla_jax.data.config import DataConfig, LoaderConfig, TaskData
from priorvla_jax.data.lerobot_source import DatasetSpec
from priorvla_jax.data.tokenizer import TINY_TOKENIZER_PATH
from priorvla_jax import paths
from priorvla_jax.errors import UserError
from priorvla_jax.models import configs as model_configs
from priorvla_jax.models import param_labels
from priorvla_jax.models import variants
from priorvla_jax.models.pi05 import Pi05Config
from priorvla_jax.models.priorvla import PriorVLAConfig


@dataclasses.dataclass(frozen=True)
class OptimizerConfig:
    """AdamW with one global-norm clip over all trainable parameters; warmup-cosine schedule as openpi's
    (linear warmup from peak / (warmup + 1) to peak, then cosine to `decay_lr` at `decay_steps`)."""

    peak_lr: float = 2.5e-5
    decay_lr: float = 2.5e-6
    warmup_steps: int = 1_000
    decay_steps: int = 30_000
    b1: float = 0.9
    b2: float = 0.95
    eps: float = 1e-8
    weight_decay: float = 1e-10
    clip_gradient_norm: float = 1.0
    # Multipliers on the optimiser's update (scaling gradients does nothing under Adam), per optimiser group.
    lr_multipliers: tuple[tuple[str, float], ...] = (
        ("scene_queries", 2.0),
        ("motor_queries", 4.0),
        ("action_queries", 4.0),
        ("trainable", 1.0),
    )


@dataclasses.dataclass(frozen=True)
class WeightsConfig:
    """Where the initial weights come from: `none` (random init, tiny configs), `openpi` (an openpi pi0.5
    `params/` directory; PriorVLA gets PE = it, AE = a copy, fresh queries) or `checkpoint` (our own)."""

    source: Literal["none", "openpi", "checkpoint"] = "none"
    path: str | None = None


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    name: str
    model: PriorVLAConfig | param_labels.Pi05FinetuneSpec
    data: DataConfig
    loader: LoaderConfig = LoaderConfig()
    optimizer: OptimizerConfig = OptimizerConfig()
    weights: WeightsConfig = WeightsConfig()
    exp_name: str | None = None
    seed: int = 42
    num_train_steps: int = 30_000
    ema_decay: float | None = 0.99
    grad_accum_steps: int = 1
    log_interval: int = 100
    checkpoint_dir: str = "checkpoints"
    save_interval: int = 1_000
    # Keep every checkpoint whose step is a multiple of keep_period (others are replaced by newer ones);
    # with keep_from, only from that step on (LIBERO keeps every 1k from 20k).
    keep_period: int | None = 5_000
    keep_from: int = 0
    fsdp_devices: int = 1
    wandb_enabled: bool = False
    # pi0.5 loss as openpi: mean over every step; True: mean over non-padded chunk steps only.
    mask_padded_actions: bool = False
    # Overlap data and compute: iterate the loader's prefetched batches, put the next batch on the device
    # while a step runs and read metrics lagged (finite check) or at log/save steps. False: the synchronous
    # loop (batch_at between steps, metrics read every step), kept for scripts/benchmark_training.py.
    pipelined_loop: bool = True

    @property
    def base(self) -> Pi05Config:
        return self.model.base

    def build_model(self):
        return param_labels.build_model(self.model)


# --- the registry ------------------------------------------------------------------------------------------

_REGISTRY: dict[str, TrainConfig] = {}


def register(config: TrainConfig) -> TrainConfig:
    if config.name in _REGISTRY:
        raise ValueError(f"config {config.name!r} registered twice")
    if _is_lora(config.model) and config.ema_decay is not None:
        # DESIGN.md §3 (openpi's LoRA recipe): EMA off. Applied here so that every LoRA config follows it,
        # whichever block below builds it for all variants; `--ema-decay` still overrides it.
        config = dataclasses.replace(config, ema_decay=None)
    config = _with_shipped_paths(config)
    _REGISTRY[config.name] = config
    return config


def _with_shipped_paths(config: TrainConfig) -> TrainConfig:
    """Defaults inside the project's shipped folders (the sim base, its stats) -> absolute paths in the
    repository, so a run finds them from any directory; user paths (datasets, outputs, command-line
    overrides, which tyro applies after this) stay relative to the current directory."""
    data = config.data
    data = dataclasses.replace(
        data,
        base_checkpoint_dir=paths.shipped(data.base_checkpoint_dir),
        tokenizer_path=paths.shipped(data.tokenizer_path),
        assets_dir=paths.shipped(data.assets_dir),
    )
    weights = dataclasses.replace(config.weights, path=paths.shipped(config.weights.path))
    return dataclasses.replace(config, data=data, weights=weights)


def _is_lora(spec) -> bool:
    return isinstance(spec, param_labels.Pi05FinetuneSpec) and spec.mode == "lora"


def names() -> list[str]:
    return sorted(_REGISTRY)


class UnknownConfigError(UserError, KeyError):
    """No registered config has this name (the message lists the closest)."""

    def __str__(self) -> str:  # KeyError would repr() the message.
        return str(self.args[0]) if self.args else ""


def get_config(name: str) -> TrainConfig:
    if name not in _REGISTRY:
        close = difflib.get_close_matches(name, _REGISTRY, n=5, cutoff=0.4)
        raise UnknownConfigError(
            f"unknown config {name!r}; closest: {close or names()[:10]} (python train.py --help lists all)"
        )
    return _REGISTRY[name]


def _base(model_name: str, **overrides) -> Pi05Config:
    return dataclasses.replace(model_configs.get_model_config(model_name), **overrides)


def _spec(variant: str, base: Pi05Config):
    return variants.get_variant(variant, base)


OPENPI_PI05_BASE = "checkpoints/openpi/pi05_base/params"  # where users put openpi's released pi05_base

# LIBERO suites (task strings as in the LeRobot conversion of LIBERO that openpi trains on).
LIBERO_SUITES: dict[str, tuple[str, ...]] = {
    "spatial": tuple(
        f"pick up the black bowl {where} and place it on the plate"
        for where in (
            "between the plate and the ramekin",
            "next to the ramekin",
            "from table center",
            "on the cookie box",
            "in the top drawer of the wooden cabinet",
            "on the ramekin",
            "next to the cookie box",
            "on the stove",
            "next to the plate",
            "on the wooden cabinet",
        )
    ),
    "object": tuple(
        f"pick up the {food} and place it in the basket"
        for food in (
            "alphabet soup", "cream cheese", "salad dressing", "bbq sauce", "ketchup",
            "tomato sauce", "butter", "milk", "chocolate pudding", "orange juice",
        )
    ),
    "goal": (
        "open the middle drawer of the cabinet",
        "put the bowl on the stove",
        "put the wine bottle on top of the cabinet",
        "open the top drawer and put the bowl inside",
        "put the bowl on top of the cabinet",
        "push the plate to the front of the stove",
        "put the cream cheese in the bowl",
        "turn on the stove",
        "put the bowl on the plate",
        "put the wine bottle on the rack",
    ),
    "10": (
        "put both the alphabet soup and the tomato sauce in the basket",
        "put both the cream cheese box and the butter in the basket",
        "turn on the stove and put the moka pot on it",
        "put the black bowl in the bottom drawer of the cabinet and close it",
        "put the white mug on the left plate and put the yellow and white mug on the right plate",
        "pick up the book and place it in the back compartment of the caddy",
        "put the white mug on the plate and put the chocolate pudding to the right of the plate",
        "put both the alphabet soup and the cream cheese box in the basket",
        "put both moka pots on the stove",
        "put the yellow and white mug in the microwave and close it",
    ),
}

LIBERO_OPTIMIZER = OptimizerConfig(peak_lr=5e-5, decay_lr=5e-5, warmup_steps=10_000, decay_steps=1_000_000)
ROBOTWIN_OPTIMIZER = OptimizerConfig()  # 1k warmup, 2.5e-5 -> 2.5e-6 cosine over 30k
ROBOTWIN_LARGE_OPTIMIZER = OptimizerConfig(peak_lr=5e-5, decay_lr=5e-6)

for _suite, _tasks in LIBERO_SUITES.items():
    for _variant in ("priorvla", "pi05_full"):
        register(
            TrainConfig(
                name=f"{_variant}_libero_{_suite}",
                model=_spec(_variant, _base("pi05", action_horizon=10)),
                data=DataConfig(
                    dataset=DatasetSpec(repo_id="physical-intelligence/libero", tasks=_tasks),
                    policy="libero",
                    action_horizon=10,
                    discrete_state_input=False,  # openpi's pi0.5 LIBERO recipe
                    base_checkpoint_dir="checkpoints/openpi/pi05_base",
                ),
                loader=LoaderConfig(global_batch_size=256, augment=True),
                optimizer=LIBERO_OPTIMIZER,
                weights=WeightsConfig("openpi", OPENPI_PI05_BASE),
                ema_decay=0.999,
                save_interval=1_000,
                keep_period=1_000,
                keep_from=20_000,
            )
        )

# RoboTwin 2.0 / bimanual ALOHA (AgileX: adapt_to_pi off); few-shot 10, standard 50, large 250 demos.
# One model per task (paper Appendix A): `--data.task <name>` picks the task's LeRobot dataset (clean
# demos of that task, converted to LeRobot v3.0 under this repo id in the local cache, or give
# `--data.dataset.root`), its prompt and its own norm-stats folder. The 13 tasks of the paper's main table,
# by their RoboTwin 2.0 ids (the ablations use a subset of them).
ROBOTWIN_TASKS: dict[str, str] = {
    "stack_bowls_two": "stack the two bowls",
    "stack_blocks_two": "stack the two blocks",
    "put_object_cabinet": "put the object into the cabinet",
    "put_bottles_dustbin": "put the bottles into the dustbin",
    "place_phone_stand": "place the phone on the stand",
    "place_dual_shoes": "place the two shoes",
    "place_object_basket": "place the object into the basket",
    "pick_dual_bottles": "pick up the two bottles",
    "open_laptop": "open the laptop",
    "move_can_pot": "move the can next to the pot",
    "lift_pot": "lift the pot",
    "handover_mic": "hand over the microphone",
    "grab_roller": "grab the roller",
}
ROBOTWIN_TASK_DATA = tuple(
    TaskData(name, repo_id=f"robotwin2/aloha_agilex_{name}", prompt=prompt) for name, prompt in ROBOTWIN_TASKS.items()
)
_ALOHA_DATA = dict(policy="aloha", policy_options=(("adapt_to_pi", False),), action_horizon=50)
for _regime, (_episodes, _batch, _opt) in {
    "fewshot": (10, 32, ROBOTWIN_OPTIMIZER),
    "standard": (50, 32, ROBOTWIN_OPTIMIZER),
    "large": (250, 128, ROBOTWIN_LARGE_OPTIMIZER),
}.items():
    for _variant in variants.VARIANTS:
        if _regime != "standard" and _variant not in ("priorvla", "pi05_full"):
            continue  # ablations are run in the standard regime (paper Table 4)
        register(
            TrainConfig(
                name=f"{_variant}_robotwin_{_regime}",
                model=_spec(_variant, _base("pi05")),
                data=DataConfig(dataset=DatasetSpec(num_episodes=_episodes), task_choices=ROBOTWIN_TASK_DATA, **_ALOHA_DATA),
                loader=LoaderConfig(global_batch_size=_batch, augment=True),
                optimizer=_opt,
                weights=WeightsConfig("openpi", OPENPI_PI05_BASE),
                ema_decay=0.99,
            )
        )

# A real robot: copy this, point `data.dataset.root` at your LeRobot dataset and pick the policy.
for _variant in ("priorvla", "pi05_full"):
    register(
        TrainConfig(
            name=f"{_variant}_real_robot_template",
            model=_spec(_variant, _base("pi05")),
            data=DataConfig(dataset=DatasetSpec(root="data/my_robot_lerobot_v3"), **_ALOHA_DATA),
            loader=LoaderConfig(global_batch_size=32, augment=True),
            optimizer=ROBOTWIN_OPTIMIZER,
            weights=WeightsConfig("openpi", OPENPI_PI05_BASE),
            ema_decay=0.99,
        )
    )

def _capped_queries(spec, n: int):
    """At most n queries per group (0 stays 0, so ablations keep their meaning)."""
    if not isinstance(spec, PriorVLAConfig):
        return spec
    return dataclasses.replace(spec, n_sq=min(spec.n_sq, n), n_mq=min(spec.n_mq, n), n_aq=min(spec.n_aq, n))


# Tiny CPU configs: 2-layer experts, 56x56 images, the project's small tokenizer, random init.
TINY_BASE = _base("pi05_tiny", action_horizon=10, max_token_len=32)
for _variant in variants.VARIANTS:
    register(
        TrainConfig(
            name=f"{_variant}_tiny",
            model=_capped_queries(_spec(_variant, TINY_BASE), 4),
            data=DataConfig(
                dataset=DatasetSpec(root="data/tiny_aloha_sim"),
                tokenizer_path=str(TINY_TOKENIZER_PATH),
                max_token_len=32,
                discrete_state_input=False,
                image_size=(56, 56),
                default_prompt="transfer the cube",
                **{**_ALOHA_DATA, "action_horizon": 10},
            ),
            loader=LoaderConfig(global_batch_size=8),
            optimizer=OptimizerConfig(peak_lr=1e-3, decay_lr=1e-4, warmup_steps=10, decay_steps=200),
            num_train_steps=200,
            ema_decay=0.99,
            log_interval=10,
            save_interval=100,
            keep_period=None,
        )
    )

# Tiny configs for the other embodiments (serving tests talk to them with openpi's example requests).
for _policy in ("libero", "droid"):
    register(
        dataclasses.replace(
            get_config("priorvla_tiny"),
            name=f"priorvla_tiny_{_policy}",
            data=dataclasses.replace(
                get_config("priorvla_tiny").data,
                dataset=DatasetSpec(root=f"data/tiny_{_policy}"),
                policy=_policy,
                policy_options=(),
                default_prompt=None,
            ),
        )
    )

# Simulated ALOHA (sim/): the project's own pretrain-then-adapt benchmark, small enough for the CPU.
# 1. `pi05_sim_base`: pi0.5 ("pi05_sim", 1.55M parameters) trained from scratch on Hard train-pool demos of
#    both tasks (scripts/pretrain_sim_base.py); the result ships in pretrained/pi05_sim_base/ (params/ and
#    assets/trossen/norm_stats.json).
# 2. `<variant>_sim`: adapts that base on a few Easy demos (the README main job runs `priorvla_sim`); the
#    base's norm stats are reused, as a frozen Prior Expert expects the normalisation it was trained with.
SIM_BASE = _base("pi05_sim")
SIM_BASE_DIR = "pretrained/pi05_sim_base"
SIM_PRETRAIN_DATA = "data/aloha_sim_hard_train"
SIM_ADAPT_DATA = "data/aloha_sim_easy_adapt"
# Demos and evaluation render the cameras at this size (the model's own); the policy transform would resize
# them the same way in training and serving, so the model's resolution can change without re-simulating.
SIM_DEMO_SIZE = (112, 112)
SIM_DEMO_NOISE = 0.01  # rad, arm-joint noise on the executed commands of the pretraining demos
# Actions executed per query (of H = 50) in the sim evaluation, chosen on train-pool validation seeds
# (docs/sim.md), never on the evaluation seeds.
SIM_EXECUTE_STEPS = 25
# The sim cameras are fixed and the cube spans a few pixels of the top view: pi0.5's random crop shifts it by
# up to 5% of the image (a third of its placement range), which helped teach the base to steer by the joint
# state instead of the image (docs/sim.md, t=0 test). Colour jitter stays on for the Hard appearances.
_SIM_LOADER = dict(augment=True, augment_geometric=False, num_workers=1)
_SIM_DATA = DataConfig(
    dataset=DatasetSpec(root=SIM_PRETRAIN_DATA),
    assets_dir="assets/pi05_sim_base",  # the pretraining set's own stats; they ship with the base
    policy="aloha",
    policy_options=(("adapt_to_pi", False),),  # the sim's joints are already in pi0's convention
    action_horizon=SIM_BASE.action_horizon,
    tokenizer_path=str(TINY_TOKENIZER_PATH),
    max_token_len=SIM_BASE.max_token_len,
    discrete_state_input=True,  # pi0.5's way of taking the 14-D joint state: its bins in the prompt
    image_size=SIM_BASE.image_resolution,  # demos are rendered at SIM_DEMO_SIZE and resized to this
)
register(
    TrainConfig(
        name="pi05_sim_base",
        model=_spec("pi05_full", SIM_BASE),
        data=_SIM_DATA,
        loader=LoaderConfig(global_batch_size=32, **_SIM_LOADER),
        optimizer=OptimizerConfig(peak_lr=5e-4, decay_lr=2e-5, warmup_steps=500, decay_steps=20_000, weight_decay=1e-4),
        num_train_steps=20_000,
        ema_decay=0.999,
        log_interval=50,
        save_interval=250,
        keep_period=None,
    )
)


for _variant in variants.VARIANTS:
    register(
        TrainConfig(
            name=f"{_variant}_sim",
            model=_capped_queries(_spec(_variant, SIM_BASE), 8),
            data=dataclasses.replace(_SIM_DATA, dataset=DatasetSpec(root=SIM_ADAPT_DATA), base_checkpoint_dir=SIM_BASE_DIR),
            loader=LoaderConfig(global_batch_size=16, **_SIM_LOADER),
            optimizer=OptimizerConfig(peak_lr=2e-4, decay_lr=2e-5, warmup_steps=50, decay_steps=600, weight_decay=1e-4),
            weights=WeightsConfig("openpi", f"{SIM_BASE_DIR}/params"),
            num_train_steps=600,
            ema_decay=0.99,
            log_interval=25,
            save_interval=200,
            keep_period=None,
        )
    )
