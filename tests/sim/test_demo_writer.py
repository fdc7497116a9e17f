"""sim/demo_writer.py and ALOHA's demos: the written dataset holds every staged frame (images, state, action, task) as LeRobot reads it
back, for ALOHA's and other shapes; the project's data pipeline loads it; reruns do no work."""

import json
import shutil

import numpy as np
import pytest

from priorvla_jax.sim import demo_writer
from priorvla_jax.sim.aloha import demos

TASKS = ("transfer_cube", "insertion")
CAMERAS = ("cam_high", "cam_left_wrist", "cam_right_wrist")
HEIGHT, WIDTH = 24, 32  # not square: a height/width swap anywhere shows


def _files(root):
    """{relative path: (size, mtime)} of every file under root and its staging folder."""
    out = {}
    for top in (root, demo_writer.staging_dir(root)):
        out |= {str(p.relative_to(top.parent)): (p.stat().st_size, p.stat().st_mtime_ns)
                for p in top.rglob("*") if p.is_file()}
    return out


@pytest.fixture(scope="module")
def demo_root(tmp_path_factory):
    """One Hard episode per task, shared read-only: a test that changes it fails here, at teardown (tests
    that need to change a dataset make their own, e.g. from a copy of this staging folder)."""
    root = tmp_path_factory.mktemp("demos") / "aloha_both"
    demos.generate(root, tasks=TASKS, mode="hard", num_episodes=1, height=HEIGHT, width=WIDTH, cameras=CAMERAS,
                   progress=False)
    before = _files(root)
    yield root
    assert _files(root) == before, "a test changed the shared demo dataset"


def test_dataset_holds_every_staged_frame(demo_root, assert_dataset_holds):
    staging = demo_writer.staging_dir(demo_root)
    staged = [demo_writer.stage_path(staging, task, 0) for task in TASKS]
    for path in staged:
        with np.load(path) as z:
            assert bool(z["success"]) and z["image_cam_high"].shape == (400, 3, HEIGHT, WIDTH), path
    assert_dataset_holds(demo_root, staged, CAMERAS)


def _stage_synthetic(path, prompt, frames, state_dim, action_dim, cameras, height, width, seed):
    """A staged successful episode of random content with the given shapes; returns its path."""
    rng = np.random.default_rng(seed)
    images = {f"image_{c}": rng.integers(0, 256, (frames, 3, height, width), dtype=np.uint8) for c in cameras}
    np.savez_compressed(path, states=rng.normal(size=(frames, state_dim)).astype(np.float32),
                        actions=rng.normal(size=(frames, action_dim)).astype(np.float32), success=True,
                        prompt=prompt, **images)
    return path


def test_writer_keeps_any_state_action_and_camera(tmp_path, assert_dataset_holds):
    """Meta-World-like episodes (4-D actions, an 8-D state, another camera name, 6x10 images, two prompts of
    different lengths, 80 Hz) are written as they are and read back frame for frame."""
    staged = [_stage_synthetic(tmp_path / "a.npz", "push the puck", 5, 8, 4, ("corner",), 6, 10, seed=0),
              _stage_synthetic(tmp_path / "b.npz", "open the drawer", 7, 8, 4, ("corner",), 6, 10, seed=1)]
    demo_writer.write_dataset(tmp_path / "ds", staged, ("corner",), "priorvla/metaworld_test", fps=80)
    assert_dataset_holds(tmp_path / "ds", staged, ("corner",), "priorvla/metaworld_test")
    assert json.loads((tmp_path / "ds" / "meta" / "info.json").read_text())["fps"] == 80


def test_writer_refuses_episodes_it_cannot_write(tmp_path):
    a = _stage_synthetic(tmp_path / "a.npz", "p", 3, 8, 4, ("corner",), 6, 10, seed=0)
    other_action = _stage_synthetic(tmp_path / "b.npz", "p", 3, 8, 5, ("corner",), 6, 10, seed=1)
    with pytest.raises(ValueError, match=r"b.npz has the features .* expected the first episode's"):
        demo_writer.write_dataset(tmp_path / "one", [a, other_action], ("corner",), "x/y", fps=50)
    with pytest.raises(ValueError, match=r"lacks \['image_side'\]"):
        demo_writer.write_dataset(tmp_path / "two", [a], ("side",), "x/y", fps=50)
    channel_last = tmp_path / "c.npz"
    np.savez(channel_last, states=np.zeros((3, 8), np.float32), actions=np.zeros((3, 4), np.float32), prompt="p",
             success=True, image_corner=np.zeros((3, 6, 10, 3), np.uint8))
    with pytest.raises(ValueError, match=r"expected image_corner uint8 \[3, 3, H, W\]"):
        demo_writer.write_dataset(tmp_path / "three", [channel_last], ("corner",), "x/y", fps=50)
    with pytest.raises(ValueError, match="no staged episodes"):
        demo_writer.write_dataset(tmp_path / "four", [], ("corner",), "x/y", fps=50)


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


def test_dataset_metadata_and_resume(demo_root, tmp_path, capsys):
    import pandas as pd  # LeRobot v3.0 keeps the task table in meta/tasks.parquet, indexed by the prompt

    info = json.loads((demo_root / "meta" / "info.json").read_text())
    assert info["total_episodes"] == 2 and info["total_frames"] == 800 and info["fps"] == 50
    tasks = list(pd.read_parquet(demo_root / "meta" / "tasks.parquet").index)
    assert sorted(tasks) == sorted(["Transfer the cube.", "Insert the peg into the socket."])
    assert info["features"]["observation.images.cam_high"]["shape"] == [HEIGHT, WIDTH, 3]
    assert info["features"]["action"]["shape"] == [14]
    # This test's own dataset from a copy of the staged episodes, killed while writing (LeRobot had written
    # part of it, meta/info.json included, in the staging folder's partial/): the rerun rebuilds it from the
    # staged episodes, simulating nothing, and the root appears only once whole.
    root = tmp_path / "aloha_both"
    shutil.copytree(demo_writer.staging_dir(demo_root), demo_writer.staging_dir(root))
    partial = demo_writer.staging_dir(root) / demo_writer.PARTIAL
    shutil.copytree(demo_root / "meta", partial / "meta")
    (partial / "data" / "chunk-000").mkdir(parents=True)
    (partial / "data" / "chunk-000" / "file-000.parquet").write_bytes(b"truncated")
    kw = dict(tasks=TASKS, mode="hard", num_episodes=1, height=HEIGHT, width=WIDTH, progress=False)
    assert not root.exists()
    demos.generate(root, **kw)
    assert "0 episodes simulated" in capsys.readouterr().out
    assert json.loads((root / "meta" / "info.json").read_text())["total_frames"] == 800
    assert not partial.exists()
    import pandas as pd

    frames = pd.read_parquet(root / "data" / "chunk-000" / "file-000.parquet")
    assert len(frames) == 800
    with pytest.raises(ValueError, match="other settings"):
        shutil.rmtree(root)
        demos.generate(root, **{**kw, "mode": "easy"})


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
        a = np.load(demo_writer.stage_path(demo_writer.staging_dir(tmp_path / "one"), "transfer_cube", seed))
        b = np.load(demo_writer.stage_path(demo_writer.staging_dir(tmp_path / "two"), "transfer_cube", seed))
        np.testing.assert_array_equal(a["states"], b["states"])
        np.testing.assert_array_equal(a["actions"], b["actions"])
    with pytest.raises(ValueError, match="workers must be at least 1"):
        demos.generate(tmp_path / "bad", workers=0, **kw)


def _finished_dataset(tmp_path):
    """(root, staging): a dataset folder that looks complete (meta/info.json) and its empty staging folder."""
    root = tmp_path / "done"
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text("{}")
    staging = demo_writer.staging_dir(root)
    staging.mkdir()
    return root, staging


def test_a_finished_dataset_made_with_other_settings_is_not_reused(tmp_path, capsys):
    """generate() on a complete dataset checks the staged settings first: other noise settings raise (they
    are other data), and settings staged before window noise existed count as window_noise 0."""
    root, staging = _finished_dataset(tmp_path)
    legacy = {"tasks": ["transfer_cube"], "mode": "easy", "pool": "train", "height": 32, "width": 32,
              "cameras": ["cam_high"], "start_seed": 0, "noise": 0.01, "max_steps": 400}
    (staging / "settings.json").write_text(json.dumps(legacy))
    kw = dict(tasks=("transfer_cube",), mode="easy", num_episodes=1, height=32, width=32, cameras=("cam_high",),
              progress=False, noise=0.01)
    demos.generate(root, **kw)
    assert "already complete" in capsys.readouterr().out
    with pytest.raises(ValueError, match=r"other settings \(window_noise: 0.0; asked for window_noise: 0.03\)"):
        demos.generate(root, window_noise=0.03, **kw)
    assert json.loads((staging / "settings.json").read_text()) == legacy  # the failed call changed nothing


def test_hard_demos_from_an_older_scene_revision_are_not_reused(tmp_path, capsys):
    """Hard demos staged before the scene revision was recorded (revision 1: the table 15 mm too high) or
    with another revision raise, naming the revisions; current ones are reused."""
    from priorvla_jax.sim.aloha import scenes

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


def _tree_bytes(top):
    """{relative path: bytes} of every file under top, and the set of its folders."""
    files = {str(p.relative_to(top)): p.read_bytes() for p in top.rglob("*") if p.is_file()}
    return files, {str(p.relative_to(top)) for p in top.rglob("*") if p.is_dir()}


@pytest.mark.parametrize("where", ["root", "staging"])
def test_a_users_folder_is_refused_and_survives_byte_for_byte(demo_root, tmp_path, where):
    """A --root (or its <root>.staging) that holds the user's files and no finished dataset is refused with
    one message naming it, before anything is simulated or written; every file and folder stays as it was.
    (The old writer deleted a root without meta/info.json.)"""
    from priorvla_jax.errors import UserError

    root = tmp_path / "mine"
    user = root if where == "root" else demo_writer.staging_dir(root)
    (user / "notes").mkdir(parents=True)
    (user / "notes" / "experiment.txt").write_text("a user's notes")
    (user / "weights.bin").write_bytes(bytes(range(256)))
    before = _tree_bytes(tmp_path)
    with pytest.raises(UserError, match=f"{user} exists") as err:
        demos.generate(root, tasks=("transfer_cube",), mode="easy", num_episodes=1, height=HEIGHT, width=WIDTH,
                       cameras=("cam_high",), progress=False, max_steps=5)
    assert isinstance(err.value, FileExistsError) and "\n" not in str(err.value)
    assert _tree_bytes(tmp_path) == before
    # The writer itself refuses it too (a caller that skips open_staging), even with staged episodes.
    staged = [demo_writer.stage_path(demo_writer.staging_dir(demo_root), "transfer_cube", 0)]
    with pytest.raises(UserError, match="exists"):
        demo_writer.write_dataset(root, staged, CAMERAS, "x/y", fps=50)
    assert _tree_bytes(tmp_path) == before


def test_an_empty_root_folder_is_used(demo_root, tmp_path):
    """An empty folder the user made for the dataset is no one's data: the dataset is written there."""
    root = tmp_path / "empty"
    root.mkdir()
    demo_writer.write_dataset(root, [demo_writer.stage_path(demo_writer.staging_dir(demo_root), "transfer_cube", 0)], CAMERAS, "x/y", fps=50)
    assert demo_writer.is_complete(root) and json.loads((root / "meta" / "info.json").read_text())["total_episodes"] == 1
