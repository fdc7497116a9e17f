"""The training config dataclasses, the registry of named configs and the pieces the config families share.

The families (one file each, beside this one) register their configs when `priorvla_jax.training.configs`
is imported; `priorvla_jax.training.config` re-exports all of it under its old names.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from priorvla_jax import paths
from priorvla_jax.data.data_config import DataConfig, LoaderConfig
from priorvla_jax.errors import SettingError, UserError, unknown_name_message
from priorvla_jax.models import model_configs, specs, variants
from priorvla_jax.models.pi05 import Pi05Config
from priorvla_jax.models.priorvla import PriorVLAConfig


@dataclasses.dataclass(frozen=True)
class OptimizerConfig:
    """AdamW with one global-norm clip over all trainable parameters; warmup-cosine schedule as openpi's
    (linear warmup from peak / (warmup + 1) to peak, then cosine to `decay_lr` at `decay_steps`)."""

    peak_lr: float = 2.5e-5  # learning rate at the end of the warmup
    decay_lr: float = 2.5e-6  # learning rate the cosine reaches at `decay_steps` (and keeps after it)
    warmup_steps: int = 1_000  # steps of the linear warmup
    decay_steps: int = 30_000  # step at which the cosine ends
    b1: float = 0.9  # Adam's first-moment decay
    b2: float = 0.95  # Adam's second-moment decay
    eps: float = 1e-8  # Adam's epsilon
    weight_decay: float = 1e-10  # AdamW's decoupled weight decay
    clip_gradient_norm: float = 1.0  # clip the global norm of all trainable gradients to this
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

    source: Literal["none", "openpi", "checkpoint"] = "none"  # none / openpi / checkpoint, as above
    path: str | None = None  # the `params/` directory to load (openpi, checkpoint)


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """One training run: model, data, batching, optimiser, initial weights and the loop's schedule."""

    name: str  # the registered name; checkpoints go to <checkpoint_dir>/<name>/<exp_name>/
    model: PriorVLAConfig | specs.Pi05FinetuneSpec  # PriorVLA (or an ablation) or a pi0.5 baseline
    data: DataConfig  # dataset, robot policy, normalisation, tokenizer
    loader: LoaderConfig = LoaderConfig()  # batch size, workers, augmentation
    optimizer: OptimizerConfig = OptimizerConfig()  # AdamW and its schedule
    weights: WeightsConfig = WeightsConfig()  # the initial weights
    exp_name: str | None = None  # the run's name under <checkpoint_dir>/<name>/ (required to train)
    seed: int = 42  # parameter init, the per-step noise/time draws and the loader's shuffling (replaces loader.seed)
    num_train_steps: int = 30_000  # optimiser steps in all (a resumed run continues up to this)
    ema_decay: float | None = 0.99  # EMA of the trainable parameters; None: no EMA (LoRA configs)
    grad_accum_steps: int = 1  # micro-batches per step; the step equals one step on the whole batch
    log_interval: int = 100  # steps between logged metrics
    checkpoint_dir: str = "checkpoints"  # root folder of all runs' checkpoints
    save_interval: int = 1_000  # steps between checkpoints (the last step is always saved)
    # Keep every checkpoint whose step is a multiple of keep_period (others are replaced by newer ones);
    # with keep_from, only from that step on (LIBERO keeps every 1k from 20k).
    keep_period: int | None = 5_000
    keep_from: int = 0  # keep_period applies from this step on
    fsdp_devices: int = 1  # devices per FSDP group: parameters and optimiser state are sharded over them
    wandb_enabled: bool = False  # log metrics to Weights & Biases (project priorvla-jax)
    # pi0.5 loss as openpi: mean over every step; True: mean over non-padded chunk steps only.
    mask_padded_actions: bool = False
    # Overlap data and compute: iterate the loader's prefetched batches, put the next batch on the device
    # while a step runs and read metrics lagged (finite check) or at log/save steps. False: the synchronous
    # loop (batch_at between steps, metrics read every step), kept for scripts/perf/training.py.
    pipelined_loop: bool = True
    # The train step with unrolled layer loops and the CPU ops (`Pi05Config.unroll_layers`, `.cpu_ops`;
    # parameters and math unchanged): on the CPU at the ALOHA / Meta-World widths 1.3-1.6x faster
    # (docs/training.md). Sampling keeps the scanned loops and plain ops (at batch 1 the scan was as fast
    # or faster), and so do the full-size configs (compile time; the ops were measured on the CPU only).
    cpu_fast_step: bool = False

    @property
    def base(self) -> Pi05Config:
        return self.model.base

    def build_model(self):
        return specs.build_model(self.model)

    def build_train_model(self):
        """The model the train step runs: `build_model()`'s, with `cpu_fast_step` applied."""
        if not self.cpu_fast_step:
            return self.build_model()
        base = dataclasses.replace(self.model.base, unroll_layers=True, cpu_ops=True)
        return specs.build_model(dataclasses.replace(self.model, base=base))


# --- the registry ------------------------------------------------------------------------------------------

_REGISTRY: dict[str, TrainConfig] = {}


def register(config: TrainConfig) -> TrainConfig:
    if config.name in _REGISTRY:
        raise ValueError(f"config {config.name!r} registered twice")
    if _is_lora(config.model) and config.ema_decay is not None:
        # openpi's LoRA recipe: EMA off (docs/training.md). Applied here so that every LoRA config follows it,
        # whichever family builds it; `--ema-decay` still overrides it.
        config = dataclasses.replace(config, ema_decay=None)
    config = _with_shipped_paths(config)
    _REGISTRY[config.name] = config
    return config


def _with_shipped_paths(config: TrainConfig) -> TrainConfig:
    """Defaults inside the project's shipped folders (the ALOHA and Meta-World bases, their stats) -> absolute
    paths in the repository, so a run finds them from any directory; user paths (datasets, outputs,
    command-line overrides, which tyro applies after this) stay relative to the current directory."""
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
    return isinstance(spec, specs.Pi05FinetuneSpec) and spec.mode == "lora"


def names() -> list[str]:
    return sorted(_REGISTRY)


class UnknownConfigError(UserError, KeyError):
    """No registered config has this name (the message lists the closest)."""

    def __str__(self) -> str:  # KeyError would repr() the message.
        return str(self.args[0]) if self.args else ""


def get_config(name: str) -> TrainConfig:
    if name not in _REGISTRY:
        message = unknown_name_message("config", name, names(), n=5, cutoff=0.4, shown=names()[:10])
        raise UnknownConfigError(f"{message} (python train.py --help lists all)")
    return _REGISTRY[name]


# --- pieces the families share -----------------------------------------------------------------------------

OPENPI_PI05_BASE = "checkpoints/openpi/pi05_base/params"  # where users put openpi's released pi05_base

# ALOHA data as RoboTwin 2.0's AgileX arms record it: pi0's joint convention already (adapt_to_pi off), H 50.
ALOHA_DATA = dict(policy="aloha", policy_options=(("adapt_to_pi", False),), action_horizon=50)


def model_base(model_name: str, **overrides) -> Pi05Config:
    """A named pi0.5 model config (`models/model_configs.py`) with some fields replaced."""
    return dataclasses.replace(model_configs.get_model_config(model_name), **overrides)


def spec(variant: str, base: Pi05Config):
    """The model spec of a named variant (`models/variants.py`) on this base."""
    return variants.get_variant(variant, base)


def capped_queries(spec, n: int):
    """At most n queries per group (0 stays 0, so ablations keep their meaning)."""
    if not isinstance(spec, PriorVLAConfig):
        return spec
    return dataclasses.replace(spec, n_sq=min(spec.n_sq, n), n_mq=min(spec.n_mq, n), n_aq=min(spec.n_aq, n))


def variant_of(name: str, family_suffix: str) -> str:
    """The variant a config name starts with: `priorvla_no_sq_tiny` -> `priorvla_no_sq` (suffix `_tiny`)."""
    if not name.endswith(family_suffix):
        raise SettingError(f"config name {name!r} does not end with {family_suffix!r}")
    return name[: -len(family_suffix)]


def check_one_per_variant(config_names, family_suffix: str) -> None:
    """A family that has every variant lists them all: fail at import when one is missing."""
    listed = {variant_of(n, family_suffix) for n in config_names}
    if listed != set(variants.VARIANTS):
        missing, unknown = sorted(set(variants.VARIANTS) - listed), sorted(listed - set(variants.VARIANTS))
        raise AssertionError(f"the *{family_suffix} configs must cover every variant: missing {missing}, unknown {unknown}")
