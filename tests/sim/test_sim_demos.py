"""sim.demos: a dataset of one episode per task that the project's data pipeline loads; reruns do no work."""

import numpy as np
import pytest

from priorvla_jax.sim import demos

TASKS = ("transfer_cube", "insertion")


@pytest.fixture(scope="module")
def demo_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("demos") / "aloha_both"
    demos.generate(root, tasks=TASKS, mode="hard", num_episodes=1, height=32, width=32,
                   cameras=("cam_high", "cam_left_wrist", "cam_right_wrist"), progress=False)
    return root


def test_dataset_loads_through_data_pipeline(demo_root, tmp_path):
    import policies  # noqa: F401  (registers the robot policies DataConfig names)
    from priorvla_jax.data.compute_norm_stats import compute_norm_stats
    from priorvla_jax.data.data_config import DataConfig, LoaderConfig
    from priorvla_jax.data.lerobot_source import DatasetSpec
    from priorvla_jax.data.loader import DataLoader
    from priorvla_jax.data.normalize import load_norm_stats
    from priorvla_jax.data.tokenizer import TINY_TOKENIZER_PATH

    config = DataConfig(dataset=DatasetSpec(root=str(demo_root)), policy="aloha", policy_options=(("adapt_to_pi", False),),
                        action_horizon=10, tokenizer_path=str(TINY_TOKENIZER_PATH), max_token_len=200,
                        assets_dir=str(tmp_path / "assets"))
    stats = load_norm_stats(compute_norm_stats(config, progress=False))
    batch = DataLoader(config, LoaderConfig(global_batch_size=4, seed=0), norm_stats=stats).batch_at(0)
    assert batch["state"].shape == (4, 32) and batch["actions"].shape == (4, 10, 32)
    assert not batch["state"][:, 14:].any() and not batch["actions"][:, :, 14:].any()
    for cam in ("base_0_rgb", "left_wrist_0_rgb", "right_wrist_0_rgb"):
        assert batch["images"][cam].shape == (4, 224, 224, 3)
        assert batch["image_masks"][cam].all()


def test_dataset_contents_and_resume(demo_root, capsys):
    import json

    info = json.loads((demo_root / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 2 and info["total_frames"] == 800 and info["fps"] == 50
    import pandas as pd  # LeRobot v3.0 keeps the task table in meta/tasks.parquet, indexed by the prompt

    tasks = list(pd.read_parquet(demo_root / "meta" / "tasks.parquet").index)
    assert sorted(tasks) == sorted(["Transfer the cube.", "Insert the peg into the socket."])
    assert info["features"]["observation.images.cam_high"]["shape"] == [32, 32, 3]
    assert info["features"]["action"]["shape"] == [14]
    staging = demos.staging_dir(demo_root)
    for task in TASKS:
        staged = demos.stage_path(staging, task, 0)
        assert bool(np.load(staged)["success"]), task
    # Killed before writing: the rerun rebuilds from the staged episodes, simulating nothing.
    import shutil

    shutil.rmtree(demo_root)
    demos.generate(demo_root, tasks=TASKS, mode="hard", num_episodes=1, height=32, width=32, progress=False)
    assert "0 episodes simulated" in capsys.readouterr().out
    assert json.loads((demo_root / "meta" / "info.json").read_text())["total_episodes"] == 2
    with pytest.raises(ValueError, match="other settings"):
        shutil.rmtree(demo_root)
        demos.generate(demo_root, tasks=TASKS, mode="easy", num_episodes=1, height=32, width=32, progress=False)


def test_worker_processes_keep_the_same_seeds_and_episodes(tmp_path):
    """Two simulator processes stage the same episodes (bit for bit) as one, and keep the same seeds: the
    first num_episodes successes in seed order. Short 30-step episodes keep it fast."""
    kw = dict(tasks=("transfer_cube",), mode="hard", num_episodes=2, height=16, width=16, cameras=("cam_high",),
              progress=False, max_steps=30, noise=0.01, window_noise=0.03)
    # 30 steps never reach success: every seed fails, so both runs try max_attempts seeds and keep none.
    for workers, name in ((1, "one"), (2, "two")):
        with pytest.raises(RuntimeError, match="no successful transfer_cube episode in seeds 0..2"):
            demos.generate(tmp_path / name, max_attempts=3, workers=workers, **kw)
    for seed in range(3):
        a = np.load(demos.stage_path(demos.staging_dir(tmp_path / "one"), "transfer_cube", seed))
        b = np.load(demos.stage_path(demos.staging_dir(tmp_path / "two"), "transfer_cube", seed))
        np.testing.assert_array_equal(a["states"], b["states"])
        np.testing.assert_array_equal(a["actions"], b["actions"])
    with pytest.raises(ValueError, match="workers must be at least 1"):
        demos.generate(tmp_path / "bad", workers=0, **kw)


def _finished_dataset(tmp_path):
    """(root, staging): a dataset folder that looks complete (meta/info.json) and its empty staging folder."""
    root = tmp_path / "done"
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text("{}")
    staging = demos.staging_dir(root)
    staging.mkdir()
    return root, staging


def test_a_finished_dataset_made_with_other_settings_is_not_reused(tmp_path, capsys):
    """generate() on a complete dataset checks the staged settings first: other noise settings raise (they
    are other data), and settings staged before window noise existed count as window_noise 0."""
    import json

    root, staging = _finished_dataset(tmp_path)
    legacy = {"tasks": ["transfer_cube"], "mode": "easy", "pool": "train", "height": 32, "width": 32,
              "cameras": ["cam_high"], "start_seed": 0, "noise": 0.01, "max_steps": 400}
    (staging / "settings.json").write_text(json.dumps(legacy))
    kw = dict(tasks=("transfer_cube",), mode="easy", num_episodes=1, height=32, width=32, cameras=("cam_high",),
              progress=False, noise=0.01)
    demos.generate(root, **kw)
    assert "already complete" in capsys.readouterr().out
    with pytest.raises(ValueError, match="other settings.*'window_noise': 0.03"):
        demos.generate(root, window_noise=0.03, **kw)
    assert json.loads((staging / "settings.json").read_text()) == legacy  # the failed call changed nothing


def test_hard_demos_from_an_older_scene_revision_are_not_reused(tmp_path, capsys):
    """Hard demos staged before the scene revision was recorded (revision 1: the table 15 mm too high) or
    with another revision raise, naming the revisions; current ones are reused."""
    import json

    from priorvla_jax.sim import scenes

    root, staging = _finished_dataset(tmp_path)
    current = {"tasks": ["transfer_cube"], "mode": "hard", "pool": "train", "height": 32, "width": 32,
               "cameras": ["cam_high"], "start_seed": 0, "noise": 0.0, "window_noise": 0.0, "max_steps": 400,
               "hard_scene_revision": scenes.HARD_SCENE_REVISION}
    kw = dict(tasks=("transfer_cube",), mode="hard", num_episodes=1, height=32, width=32, cameras=("cam_high",),
              progress=False)
    (staging / "settings.json").write_text(json.dumps(current))
    demos.generate(root, **kw)
    assert "already complete" in capsys.readouterr().out
    legacy = {k: v for k, v in current.items() if k != "hard_scene_revision"}
    for staged in (legacy, {**current, "hard_scene_revision": scenes.HARD_SCENE_REVISION + 1}):
        (staging / "settings.json").write_text(json.dumps(staged))
        old = staged.get("hard_scene_revision", 1)
        with pytest.raises(ValueError, match=f"Hard scenes are revision {old}, the simulator's are {scenes.HARD_SCENE_REVISION}"):
            demos.generate(root, **kw)
