"""Meta-World's tasks: names, prompts, difficulty groups, scripted policies and the ML45 split.

Prompts, groups and the task -> scripted-policy table are LeRobot's (`lerobot/envs/metaworld_config.json`,
the SmolVLA paper's easy / medium / hard / very-hard groups); the ML45 train / test split is Meta-World's
own (`metaworld.env_dict.ML45_V3`). Names here drop Meta-World's "-v3" suffix ("drawer-open").
"""

from __future__ import annotations

import functools
import importlib.util
import json
import pathlib

VERSION_SUFFIX = "-v3"
GROUPS = ("easy", "medium", "hard", "very_hard")


@functools.cache
def _lerobot_table() -> dict:
    # Found without importing lerobot (its import pulls in torch: seconds, in every demo worker).
    spec = importlib.util.find_spec("lerobot")
    if spec is None or spec.origin is None:
        raise ModuleNotFoundError("lerobot is not installed; install the project from requirements.lock")
    path = pathlib.Path(spec.origin).parent / "envs" / "metaworld_config.json"
    if not path.is_file():
        raise FileNotFoundError(f"no {path}: lerobot 0.4.4 ships the Meta-World task table there "
                                "(reinstall the project from requirements.lock)")
    return json.loads(path.read_text())


def _strip(name: str) -> str:
    return name.removesuffix(VERSION_SUFFIX)


@functools.cache
def all_tasks() -> tuple[str, ...]:
    """The 50 Meta-World tasks, sorted."""
    return tuple(sorted(_strip(n) for n in _lerobot_table()["TASK_DESCRIPTIONS"]))


def check_task(task: str) -> str:
    if task not in all_tasks():
        close = [t for t in all_tasks() if task.removesuffix(VERSION_SUFFIX) in t][:5]
        hint = f" (did you mean {close}?)" if close else ""
        raise ValueError(f"unknown Meta-World task {task!r}{hint}; tasks are named without '-v3': {list(all_tasks())}")
    return task


def prompt(task: str) -> str:
    """The task's sentence (LeRobot's), ending with a period as the ALOHA prompts do."""
    text = _lerobot_table()["TASK_DESCRIPTIONS"][check_task(task) + VERSION_SUFFIX].strip()
    return text if text.endswith(".") else text + "."


def group(task: str) -> str:
    """The task's difficulty group (easy / medium / hard / very_hard)."""
    for g, names in _lerobot_table()["DIFFICULTY_TO_TASKS"].items():
        if check_task(task) + VERSION_SUFFIX in names:
            return g
    raise ValueError(f"Meta-World task {task!r} is in no difficulty group of LeRobot's table")


def expert_class_name(task: str) -> str:
    """The name of the task's scripted policy class in `metaworld.policies`."""
    return _lerobot_table()["TASK_POLICY_MAPPING"][check_task(task) + VERSION_SUFFIX]


@functools.cache
def ml45_split() -> dict[str, tuple[str, ...]]:
    """{"train": the 45 ML45 train tasks, "test": the 5 held-out ones}, in Meta-World's order."""
    from metaworld.env_dict import ML45_V3

    return {k: tuple(_strip(n) for n in ML45_V3[k]) for k in ("train", "test")}


@functools.cache
def ml10_split() -> dict[str, tuple[str, ...]]:
    from metaworld.env_dict import ML10_V3

    return {k: tuple(_strip(n) for n in ML10_V3[k]) for k in ("train", "test")}


# The base's pretraining tasks: 20 ML45 train tasks whose goal the camera shows. The easy group minus reach and
# reach-wall (the goal is a 3-5 pixel marker floating in the air that one camera cannot place in depth) and minus
# dial-turn, handle-pull, handle-pull-side, lever-pull and peg-unplug-side (0/3 Easy on the validation seeds for
# both earlier bases: the arm reaches the part and stalls at contact), plus coffee-push (medium group).
# Never an ML45 test task (docs/metaworld.md).
BASE_TASKS = (
    "button-press", "button-press-topdown", "button-press-topdown-wall", "button-press-wall", "coffee-button",
    "coffee-push", "door-close", "door-open", "drawer-close", "drawer-open", "faucet-close", "faucet-open",
    "handle-press", "handle-press-side", "plate-slide", "plate-slide-back", "plate-slide-back-side",
    "plate-slide-side", "window-close", "window-open",
)
