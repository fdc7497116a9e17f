"""Labelled renders for the vision stage: labels are where the objects are, views move them, and the
parallel split changes nothing."""

import numpy as np

from priorvla_jax.sim import env as env_lib
from priorvla_jax.sim import object_views


def test_first_view_is_the_episode_scene_and_other_views_move_the_objects():
    out = object_views.render_views("insertion", "hard", "train", [3, 4], views_per_scene=3, size=32)
    imgs, xy, mask = out["images/cam_high"], out["xy"], out["mask"]
    assert imgs.shape == (6, 3, 32, 32) and imgs.dtype == np.uint8
    assert mask.all() and xy.shape == (6, object_views.NUM_LABELS)  # peg xy + socket xy
    # View 0 of each scene: the episode's own poses (what reset(seed) places).
    for row, seed in ((0, 3), (3, 4)):
        np.testing.assert_allclose(xy[row], env_lib.sample_object_poses("insertion", seed)[:, :2].ravel(), atol=1e-6)
    # Other views: the objects elsewhere, and the picture changes with them.
    assert np.abs(xy[1] - xy[0]).max() > 1e-3 and np.abs(imgs[1].astype(int) - imgs[0]).max() > 0
    tc = object_views.render_views("transfer_cube", "easy", "train", [0], views_per_scene=1, size=16)
    assert tc["mask"][0].tolist() == [True, True, False, False] and tc["xy"][0, 2:].tolist() == [0.0, 0.0]


def test_parallel_renders_equal_serial():
    kw = dict(tasks=("transfer_cube",), mode="hard", pool="train", seeds=[7, 8, 9], views_per_scene=2, size=16)
    serial = object_views.render_views_parallel(**kw, workers=1)
    parallel = object_views.render_views_parallel(**kw, workers=2)
    assert serial.keys() == parallel.keys()
    for k in serial:
        np.testing.assert_array_equal(serial[k], parallel[k], err_msg=k)
