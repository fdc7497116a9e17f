"""The vision stage learns a position that is only in the pixels, and hands back SigLIP in pi0.5's layout."""

import jax
import numpy as np
import pytest

from priorvla_jax.models import tree_paths
from priorvla_jax.training import config as config_lib
from priorvla_jax.training import vision_stage


def _squares(n, rng, size=56):
    """Dark images with one bright 6x6 square; the label is its centre (pixels), a known function of the image."""
    imgs = np.full((n, 3, size, size), 30, np.uint8)
    xy = rng.integers(3, size - 3, size=(n, 2))
    for i, (x, y) in enumerate(xy):
        imgs[i, :, y - 3:y + 3, x - 3:x + 3] = 230
    labels = np.zeros((n, 4), np.float32)
    labels[:, :2] = xy
    mask = np.zeros((n, 4), bool)
    mask[:, :2] = True
    return imgs, labels, mask


def test_localizer_learns_a_pixel_position_and_returns_siglip_params():
    rng = np.random.default_rng(0)
    imgs, xy, mask = _squares(400, rng)
    train_rows, val_rows = np.arange(340), np.arange(340, 400)
    cfg = vision_stage.VisionStageConfig(steps=1000, batch_size=32, lr=1e-3)
    img, report = vision_stage.train_localizer("mu/14", 32, imgs, xy, mask, train_rows, val_rows, cfg, log=None)
    rmse = np.asarray(report["val_rmse_m"][:2])
    std = xy[val_rows, :2].std(0)
    assert np.all(rmse < 0.5 * std), (rmse, std)  # far better than predicting the mean
    assert report["val_rmse_m"][2:] == [None, None]  # masked labels never count
    # The SigLIP subtree has the tiny pi0.5's own structure and shapes (the probe head is not in it).
    want = config_lib.get_config("pi05_full_tiny").build_model().param_shapes()["PaliGemma"]["img"]
    got_flat, want_flat = tree_paths.flatten(jax.device_get(img)), tree_paths.flatten(want)
    assert got_flat.keys() == want_flat.keys()
    assert all(tuple(got_flat[k].shape) == tuple(want_flat[k].shape) for k in want_flat)


def test_scene_split_holds_out_whole_scenes_per_task():
    train, val = vision_stage.split_scenes(10, 2, 3, 0.2)
    assert len(val) == 2 * 2 * 3 and len(train) == 2 * 8 * 3
    assert set(train).isdisjoint(val) and sorted([*train, *val]) == list(range(60))
    assert {r // 3 for r in val} == {8, 9, 18, 19}  # the last two scenes of each task


def test_stack_cameras_repeats_labels_per_camera_and_holds_out_the_same_scenes():
    n = 6
    views = {"images/cam_high": np.full((n, 3, 4, 4), 1, np.uint8), "images/cam_left_wrist": np.full((n, 3, 4, 4), 2, np.uint8),
             "xyz": np.arange(n * 6, dtype=np.float32).reshape(n, 6), "mask": np.ones((n, 6), bool)}
    images, labels, mask, train, val = vision_stage.stack_cameras(
        views, ("cam_high", "cam_left_wrist"), np.array([0, 1, 2, 3]), np.array([4, 5]))
    assert images.shape == (2 * n, 3, 4, 4) and labels.shape == mask.shape == (2 * n, 6)
    assert images[:n].max() == 1 and images[n:].min() == 2  # camera-major
    np.testing.assert_array_equal(labels[n:], views["xyz"])
    assert train.tolist() == [0, 1, 2, 3, 6, 7, 8, 9]
    assert {c: r.tolist() for c, r in val.items()} == {"cam_high": [4, 5], "cam_left_wrist": [10, 11]}
    # With xy_cameras, the other cameras' rows count z only (labels x, y, z per object).
    _, _, mask, train, _ = vision_stage.stack_cameras(views, ("cam_high", "cam_left_wrist"), np.arange(4),
                                                      np.arange(4, 6), xy_cameras=("cam_high",), xy_repeat=2)
    assert mask[:n].all() and mask[n:].tolist() == [[False, False, True] * 2] * n
    assert sorted(train.tolist()) == [0, 0, 1, 1, 2, 2, 3, 3, 6, 7, 8, 9]  # the xy camera's rows twice
    with pytest.raises(ValueError, match="cam_right_wrist"):
        vision_stage.stack_cameras(views, ("cam_right_wrist",), np.array([0]), np.array([1]))


def test_localizer_reports_the_validation_error_per_group():
    rng = np.random.default_rng(1)
    imgs, xy, mask = _squares(120, rng)
    cfg = vision_stage.VisionStageConfig(steps=2, batch_size=8)
    _, report = vision_stage.train_localizer("mu/14", 32, imgs, xy, mask, np.arange(100),
                                             {"a": np.arange(100, 110), "b": np.arange(110, 120)}, cfg, log=None)
    assert set(report["val_rmse_m_by"]) == {"a", "b"}
    # The overall error pools both groups' squared errors (equal sizes: the mean of the squares).
    a, b = np.asarray(report["val_rmse_m_by"]["a"][:2]), np.asarray(report["val_rmse_m_by"]["b"][:2])
    np.testing.assert_allclose(report["val_rmse_m"][:2], np.sqrt((a**2 + b**2) / 2), rtol=1e-5)
