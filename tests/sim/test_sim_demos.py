"""generate_demos.py: a 2-episode dataset that the project's data pipeline loads; reruns do no work."""

import importlib.util
import pathlib

import numpy as np
import pytest

SCRIPT = pathlib.Path(__file__).parents[2] / "scripts" / "generate_demos.py"


def _load_script():
    spec = importlib.util.spec_from_file_location("generate_demos", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def demo_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("demos") / "aloha_cube"
    _load_script().main(root=str(root), task="transfer_cube", mode="hard", num_episodes=2, height=32, width=32,
                        cameras=("cam_high", "cam_left_wrist", "cam_right_wrist"))
    return root


def test_dataset_loads_through_data_pipeline(demo_root, tmp_path):
    from priorvla_jax.data.compute_norm_stats import compute_norm_stats
    from priorvla_jax.data.config import DataConfig, LoaderConfig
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
    assert info["total_episodes"] == 2 and info["total_frames"] == 600 and info["fps"] == 50
    assert info["features"]["observation.images.cam_high"]["shape"] == [32, 32, 3]
    assert info["features"]["action"]["shape"] == [14]
    staged = sorted((demo_root.parent / f"{demo_root.name}.staging").glob("seed_*.npz"))
    assert len(staged) >= 2 and all(bool(np.load(p)["success"]) for p in staged[:2])
    # Killed before writing: the rerun rebuilds from the staged episodes, simulating nothing.
    import shutil

    shutil.rmtree(demo_root)
    _load_script().main(root=str(demo_root), task="transfer_cube", mode="hard", num_episodes=2, height=32, width=32)
    assert "0 episodes simulated" in capsys.readouterr().out
    assert json.loads((demo_root / "meta" / "info.json").read_text())["total_episodes"] == 2
    with pytest.raises(ValueError, match="other settings"):
        shutil.rmtree(demo_root)
        _load_script().main(root=str(demo_root), task="transfer_cube", mode="easy", num_episodes=2, height=32, width=32)
