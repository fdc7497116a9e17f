"""RoboTwin 2.0 trains one model per task (paper Appendix A): the configs select a task by name, which
picks its dataset, prompt and norm-stats folder; no task or an unknown one is an error listing the tasks."""

from __future__ import annotations

import dataclasses
import pathlib

import pytest

from priorvla_jax.data.errors import DataKeyError
from priorvla_jax.errors import UserError
from priorvla_jax.training import config as config_lib

PAPER_TASKS = {  # paper Appendix A.2, in RoboTwin 2.0's task ids
    "stack_bowls_two", "stack_blocks_two", "put_object_cabinet", "put_bottles_dustbin", "place_phone_stand",
    "place_dual_shoes", "place_object_basket", "pick_dual_bottles", "open_laptop", "move_can_pot", "lift_pot",
    "handover_mic", "grab_roller",
}


def _robotwin_names():
    return [n for n in config_lib.names() if "_robotwin_" in n]


def test_every_robotwin_config_offers_the_papers_tasks():
    assert len(_robotwin_names()) == 15
    for name in _robotwin_names():
        data = config_lib.get_config(name).data
        assert {t.name for t in data.task_choices} == PAPER_TASKS, name
        assert data.task is None  # the task is the user's choice


def test_a_task_picks_its_dataset_prompt_and_stats_folder():
    data = dataclasses.replace(config_lib.get_config("priorvla_robotwin_fewshot").data, task="open_laptop")
    spec = data.resolved_dataset()
    assert spec.repo_id == "robotwin2/aloha_agilex_open_laptop" and spec.num_episodes == 10
    assert data.resolved_default_prompt() == "open the laptop"
    assert data.norm_stats_file() == pathlib.Path("assets/open_laptop/trossen/norm_stats.json")
    other = dataclasses.replace(data, task="lift_pot")
    assert other.norm_stats_file() != data.norm_stats_file()  # one model (and its stats) per task
    # The user's own dataset and prompt win over the table.
    mine = dataclasses.replace(data, dataset=dataclasses.replace(data.dataset, root="/data/laptop"), default_prompt="x")
    assert mine.resolved_dataset().root == "/data/laptop" and mine.resolved_dataset().repo_id is None
    assert mine.resolved_default_prompt() == "x"


def test_no_task_or_an_unknown_task_lists_the_tasks():
    data = config_lib.get_config("priorvla_robotwin_standard").data
    with pytest.raises(UserError, match="--data.task") as info:
        data.resolved_dataset()
    assert all(t in str(info.value) for t in PAPER_TASKS)
    with pytest.raises(DataKeyError, match="'open_lapto'.*closest: \\['open_laptop'") as info:
        dataclasses.replace(data, task="open_lapto").resolved_dataset()
    assert all(t in str(info.value) for t in PAPER_TASKS)
    # A config without per-task selection rejects a task.
    with pytest.raises(UserError, match="no per-task selection"):
        dataclasses.replace(config_lib.get_config("priorvla_tiny").data, task="open_laptop").resolved_dataset()


def test_train_py_without_a_task_is_one_message(tmp_path, capsys):
    import train as train_entry

    with pytest.raises(SystemExit) as info:
        train_entry.main(["train.py", "priorvla_robotwin_standard", "--exp-name", "x", "--checkpoint-dir",
                          str(tmp_path), "--no-progress"])
    err = capsys.readouterr().err
    assert info.value.code == 1 and "Traceback" not in err and "open_laptop" in err and "--data.task" in err


def test_norm_stats_of_a_task_go_to_its_folder_and_the_message_names_the_task(tmp_path, capsys):
    from priorvla_jax.data.compute_norm_stats import main as compute_main
    from priorvla_jax.data.errors import NormStatsError
    from priorvla_jax.training import sources

    data = dataclasses.replace(config_lib.get_config("priorvla_robotwin_standard").data, task="lift_pot",
                               assets_dir=str(tmp_path))
    with pytest.raises(NormStatsError, match="compute_norm_stats --config priorvla_robotwin_standard --task lift_pot"):
        sources.norm_stats_text(data, "priorvla_robotwin_standard")
    # The --task flag reaches the data config: here the task's dataset is not in the local cache.
    with pytest.raises(SystemExit) as info:
        compute_main(["--config", "priorvla_robotwin_standard", "--task", "lift_pot"])
    assert info.value.code == 1 and "robotwin2/aloha_agilex_lift_pot" in capsys.readouterr().err
