"""Starting a run as a user would: missing norm stats are an error naming the file and the command that
writes it, a failed start leaves no experiment directory behind, and train.py prints one message (no
traceback unless --debug) for a user's mistake."""

from __future__ import annotations

import dataclasses

import jax
import pytest

from priorvla_jax.data.compute_norm_stats import compute_norm_stats
from priorvla_jax.data.errors import NormStatsError
from priorvla_jax.data.lerobot_source import DatasetSpec
from priorvla_jax.tiny_checkpoint import nondegenerate
from priorvla_jax.training import checkpoints, sources, trainer
from priorvla_jax.training import config as config_lib

NAME = "priorvla_tiny_libero_start_test"


@pytest.fixture
def lerobot_cfg(tmp_path, tiny_dataset):
    """priorvla_tiny_libero on the tiny LeRobot dataset, with an empty assets folder (no stats yet)."""
    base = config_lib.get_config("priorvla_tiny_libero")
    data = dataclasses.replace(base.data, dataset=DatasetSpec(root=str(tiny_dataset.root)), repack=tiny_dataset.repack,
                               assets_dir=str(tmp_path / "assets"))
    return dataclasses.replace(base, name=NAME, data=data, exp_name="run", checkpoint_dir=str(tmp_path / "ckpt"),
                               num_train_steps=1, log_interval=1, save_interval=1,
                               loader=dataclasses.replace(base.loader, global_batch_size=2))


@pytest.fixture(scope="module")
def tiny_params():
    model = config_lib.get_config("priorvla_tiny_libero").build_model()
    return nondegenerate(jax.jit(model.init)(jax.random.key(0)), seed=1)


def test_missing_norm_stats_name_the_file_and_the_command(lerobot_cfg):
    stats_file = lerobot_cfg.data.norm_stats_file()
    with pytest.raises(NormStatsError) as info:
        sources.LeRobotBatches(lerobot_cfg.data, lerobot_cfg.loader, config_name=NAME)
    assert str(stats_file) in str(info.value)
    assert f"python -m priorvla_jax.data.compute_norm_stats --config {NAME}" in str(info.value)
    # Reusing a base checkpoint's stats: the message says where they were expected and both ways out.
    base_cfg = dataclasses.replace(lerobot_cfg.data, base_checkpoint_dir=str(stats_file.parents[2] / "base"))
    with pytest.raises(NormStatsError, match="base_checkpoint_dir=.*--data.base-checkpoint-dir None"):
        sources.norm_stats_text(base_cfg, NAME)


def test_checkpoint_assets_hold_the_stats_the_run_normalised_with(lerobot_cfg):
    """Never `{"norm_stats": {}}`: the text read when the run started, even if the file goes away."""
    path = compute_norm_stats(lerobot_cfg.data, progress=False)
    text = path.read_text()
    source = sources.LeRobotBatches(lerobot_cfg.data, lerobot_cfg.loader, config_name=NAME)
    try:
        path.unlink()
        assert source.norm_stats_json() == text
    finally:
        source.close()


def test_a_failed_start_leaves_no_experiment_dir_and_the_rerun_just_works(lerobot_cfg, tiny_params):
    exp_dir = checkpoints.experiment_dir(lerobot_cfg.checkpoint_dir, NAME, "run")
    with pytest.raises(NormStatsError):
        trainer.train(lerobot_cfg, params=tiny_params, progress=False)
    assert not exp_dir.exists()
    stats = compute_norm_stats(lerobot_cfg.data, progress=False)
    result = trainer.train(lerobot_cfg, params=tiny_params, progress=False)  # no --overwrite needed
    assert result["step"] == 1 and checkpoints.saved_steps(exp_dir) == [1]
    assert (exp_dir / "1" / "assets" / "libero" / "norm_stats.json").read_text() == stats.read_text()
    # A directory that holds a checkpoint is still protected.
    with pytest.raises(trainer.ExperimentExistsError):
        trainer.train(lerobot_cfg, params=tiny_params, progress=False)


def test_train_py_prints_one_message_for_a_user_error_and_the_traceback_with_debug(tmp_path, capsys):
    import train as train_entry

    args = ["train.py", "priorvla_tiny", "--exp-name", "x", "--checkpoint-dir", str(tmp_path / "ckpt"),
            "--data.assets-dir", str(tmp_path / "assets"), "--no-progress"]
    with pytest.raises(SystemExit) as info:
        train_entry.main(args)
    assert info.value.code == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and "--debug" in err
    assert str(tmp_path / "assets" / "trossen" / "norm_stats.json") in err
    assert "python -m priorvla_jax.data.compute_norm_stats --config priorvla_tiny" in err
    assert not (tmp_path / "ckpt").exists()
    with pytest.raises(NormStatsError):
        train_entry.main([*args, "--debug"])
    # Option mistakes are one message too.
    with pytest.raises(SystemExit) as info:
        train_entry.main(["train.py", "priorvla_tiny", "--checkpoint-dir", str(tmp_path / "ckpt")])
    assert info.value.code == 1 and "--exp-name is required" in capsys.readouterr().err
