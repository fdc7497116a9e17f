"""Training configurations: the frozen dataclasses and the registry of named configs (paper Appendix B).

    python train.py <name> --exp-name X [--field.subfield value ...]
    python train.py <name> --help      # every field, with what it means

The configs live in `training/configs/`, one file per family (libero, robotwin, real_robot, tiny, aloha,
each lists the names it registers); the dataclasses and the registry in `training/configs/base.py`. This
module re-exports both, so `config.get_config(name)`, `config.TrainConfig` and the family constants
(`config.SIM_DEMO_SIZE`, `config.ROBOTWIN_TASKS`, ...) keep working.
"""

from __future__ import annotations

from priorvla_jax.data.data_config import DataConfig, LoaderConfig, TaskData  # noqa: F401
from priorvla_jax.data.lerobot_source import DatasetSpec  # noqa: F401
from priorvla_jax.training.configs.aloha import (  # noqa: F401
    SIM_ADAPT_DATA,
    SIM_BASE,
    SIM_BASE_DIR,
    SIM_DEMO_NOISE,
    SIM_DEMO_SIZE,
    SIM_DEMO_WINDOW_NOISE,
    SIM_EXECUTE_STEPS,
    SIM_PRETRAIN_DATA,
)
from priorvla_jax.training.configs.base import (  # noqa: F401
    OPENPI_PI05_BASE,
    OptimizerConfig,
    TrainConfig,
    UnknownConfigError,
    WeightsConfig,
    get_config,
    names,
    register,
)
from priorvla_jax.training.configs.libero import LIBERO_OPTIMIZER, LIBERO_SUITES  # noqa: F401
from priorvla_jax.training.configs.robotwin import (  # noqa: F401
    ROBOTWIN_LARGE_OPTIMIZER,
    ROBOTWIN_OPTIMIZER,
    ROBOTWIN_TASK_DATA,
    ROBOTWIN_TASKS,
)
from priorvla_jax.training.configs.tiny import TINY_BASE  # noqa: F401
