"""Scripted LIBERO demos: the dataset holds the expert's successful episode frame for frame in openpi's LIBERO
layout, the project's LIBERO training config reads it (norm stats, a batch), and a rerun resumes from the
staging folder without simulating again."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from priorvla_jax.sim import demos as sim_demos
from priorvla_jax.sim.libero import demos, experts

SUITE, TASK = "libero_object", 3  # "pick up the bbq sauce and place it in the basket" (~120 steps)
RES = 32


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("libero_demos") / "ds"
    demos.generate(root, suite=SUITE, tasks=(TASK,), num_episodes=1, max_attempts=1, resolution=RES,
                   antialias=False, repo_id="test/libero_demos")
    return root


def test_dataset_holds_the_staged_episode_in_openpis_layout(dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    staged = sim_demos.stage_path(sim_demos.staging_dir(dataset), demos.stage_name(SUITE, TASK), 0)
    with np.load(staged) as z:
        want = {k: z[k] for k in z.files}
    assert bool(want["success"]) and want["actions"].shape[1] == 7 and want["states"].shape[1] == 8
    ds = LeRobotDataset("test/libero_demos", root=dataset)
    assert len(ds) == len(want["states"]) > 50
    assert {"image", "wrist_image", "state", "actions"} <= set(ds.features)
    for t in (0, len(ds) // 2, len(ds) - 1):
        frame = ds[t]
        assert frame["task"] == "pick up the bbq sauce and place it in the basket"
        np.testing.assert_array_equal(frame["state"].numpy(), want["states"][t].astype(np.float32))
        np.testing.assert_array_equal(frame["actions"].numpy(), want["actions"][t])
        for key in demos.CAMERAS:
            image = np.round(frame[key].numpy() * 255).astype(np.uint8)  # LeRobot: float [3, H, W]
            np.testing.assert_array_equal(image, want[f"image_{key}"][t])
            assert image.shape == (3, RES, RES)
    # The actions close the gripper, lift and open it again over the basket (the expert's phases).
    gripper = want["actions"][:, 6]
    closed = np.flatnonzero(gripper > 0)
    assert gripper[0] < 0 and len(closed) > 10 and gripper[closed[-1] + 1:].max(initial=-1) < 0


def test_the_libero_training_config_reads_it(dataset, tmp_path):
    from priorvla_jax.data.compute_norm_stats import compute_stats
    from priorvla_jax.data.image_tools import resize_with_pad
    from priorvla_jax.data.loader import BatchBuilder
    from priorvla_jax.data.tokenizer import TINY_TOKENIZER_PATH
    from priorvla_jax.training.config import get_config

    config = get_config("priorvla_libero_object")
    # PaliGemma's tokenizer is not shipped (openpi's cache); the tiny one tokenises the same prompts.
    data = dataclasses.replace(config.data, dataset=dataclasses.replace(config.data.dataset, root=str(dataset)),
                               tokenizer_path=str(TINY_TOKENIZER_PATH))
    stats = compute_stats(data, progress=False)
    states = np.load(sim_demos.stage_path(sim_demos.staging_dir(dataset), demos.stage_name(SUITE, TASK), 0))["states"]
    np.testing.assert_allclose(stats["state"].mean, states.mean(0), rtol=1e-4, atol=1e-5)
    batch = BatchBuilder(data, stats).build([0, 7])
    assert batch["state"].shape[0] == 2 and batch["actions"].shape[:2] == (2, data.action_horizon)
    # image -> the base camera, wrist_image -> the left wrist (resized with padding to 224), no right wrist.
    with np.load(sim_demos.stage_path(sim_demos.staging_dir(dataset), demos.stage_name(SUITE, TASK), 0)) as z:
        for camera, key in (("base_0_rgb", "image"), ("left_wrist_0_rgb", "wrist_image")):
            want = resize_with_pad(z[f"image_{key}"][7].transpose(1, 2, 0), 224, 224)
            np.testing.assert_array_equal(batch["images"][camera][1], want, err_msg=camera)
    assert batch["image_masks"]["right_wrist_0_rgb"].tolist() == [False, False]
    assert batch["image_masks"]["base_0_rgb"].tolist() == [True, True]


def test_a_rerun_resumes_from_the_staging_folder(dataset, monkeypatch):
    import shutil

    def no_simulation(*a, **k):
        raise AssertionError("a staged episode was simulated again")

    monkeypatch.setattr(experts, "run_expert", no_simulation)
    demos.generate(dataset, suite=SUITE, tasks=(TASK,), num_episodes=1, max_attempts=1, resolution=RES,
                   antialias=False, repo_id="test/libero_demos")  # complete: nothing to do
    shutil.rmtree(dataset)  # a run killed while writing: rewritten from the staged episode
    demos.generate(dataset, suite=SUITE, tasks=(TASK,), num_episodes=1, max_attempts=1, resolution=RES,
                   antialias=False, repo_id="test/libero_demos")
    assert (dataset / "meta" / "info.json").is_file()
    with pytest.raises(ValueError, match="other settings"):
        demos.generate(dataset, suite=SUITE, tasks=(TASK,), num_episodes=1, max_attempts=1, resolution=64,
                       antialias=False, repo_id="test/libero_demos")
