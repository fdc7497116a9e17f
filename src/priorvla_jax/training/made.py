"""made.json: what a checkpoint folder says of itself, beside its params/ and assets/.

A shipped base's made.json is its whole recipe (training/export.py). A training run writes a smaller one into
every step folder it saves, so that a step folder copied anywhere still says what it is for:

  config       the training config's name
  model        {"dtype": ...}: the dtype the model trained in (what a server serves it in by default)
  base         the shipped base it adapts (its folder), when the config has one
  evaluation   the closed-loop settings to evaluate it with: the base's (benchmark, actions executed per
               query, ensembling, episode cap, image size, cameras), the `tasks` of the dataset it trained on
               (as its demo writer recorded them) and `policy_config`

The evaluation client fills every setting the user leaves unset from `evaluation` (sim/evaluate.py), so that
an adapted checkpoint is evaluated on the tasks it was adapted to, not on its base's.
"""

from __future__ import annotations

import json
import pathlib
from typing import Any

from priorvla_jax.data import demo_meta
from priorvla_jax.errors import UserError

MADE_FILE = "made.json"


class MadeFileError(UserError, ValueError):
    """A made.json that is not a JSON object."""


def read(folder: str | pathlib.Path) -> dict[str, Any]:
    """The folder's made.json ({} when it has none)."""
    path = pathlib.Path(folder) / MADE_FILE
    if not path.is_file():
        return {}
    try:
        made = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise MadeFileError(f"{path} is not valid JSON ({err}); expected the object a checkpoint's made.json "
                            f"holds (config, model, evaluation, ...)") from None
    if not isinstance(made, dict):
        raise MadeFileError(f"{path} holds a {type(made).__name__}, expected a JSON object")
    return made


def evaluation_settings(checkpoint_dir: str | pathlib.Path, base_dir: str | pathlib.Path | None = None) -> dict:
    """The closed-loop settings recommended for a checkpoint: its own made.json's "evaluation", else (a step
    folder saved before runs wrote one) its base's; {} when neither has any."""
    for folder in (checkpoint_dir, *([base_dir] if base_dir else [])):
        settings = read(folder).get("evaluation")
        if isinstance(settings, dict):
            return dict(settings)
    return {}


def for_run(config) -> dict[str, Any]:
    """The made.json a training run of `config` (a TrainConfig) writes into each step folder it saves."""
    made: dict[str, Any] = {"config": config.name, "model": {"dtype": config.base.dtype}}
    base = config.data.base_checkpoint_dir
    evaluation = evaluation_settings(base) if base else {}
    if base:
        made["base"] = str(base)
    dataset = config.data.dataset
    # A spec that keeps only some of the dataset's prompts trains on a subset the writer's list does not say.
    tasks = None if dataset.tasks else demo_meta.tasks(dataset.root)
    if evaluation or tasks:
        made["evaluation"] = {**evaluation, **({"tasks": tasks} if tasks else {}), "policy_config": config.name}
    return made


def checkpoint_dtype(config, checkpoint_dir: str | pathlib.Path) -> str:
    """The dtype to serve a checkpoint in by default: its made.json's model dtype, else its config's."""
    dtype = read(checkpoint_dir).get("model", {}).get("dtype")
    return str(dtype) if dtype in ("float32", "bfloat16") else str(config.base.dtype)
