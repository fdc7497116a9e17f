"""Labelled renders for the vision stage: labels are where the objects are, views move them, and the
parallel split changes nothing."""

import numpy as np

from priorvla_jax.sim.aloha import env as env_lib
from priorvla_jax.sim.aloha import object_views, scenes


def test_first_view_is_the_episode_scene_and_other_views_move_the_objects():
    out = object_views.render_views("insertion", "hard", "train", [3, 4], views_per_scene=3, size=32)
    imgs, xy, mask = out["images/cam_high"], out["xyz"], out["mask"]
    assert imgs.shape == (6, 3, 32, 32) and imgs.dtype == np.uint8
    assert mask.all() and xy.shape == (6, object_views.NUM_LABELS)  # peg xyz + socket xyz
    # View 0 of each scene: the episode's own poses, resting on the scene's table (what reset(seed) places).
    env = env_lib.AlohaSimEnv(env_lib.SimConfig(task="insertion", cameras=(), scene=scenes.SceneConfig(mode="hard")))
    for row, seed in ((0, 3), (3, 4)):
        env.reset(seed)
        np.testing.assert_allclose(xy[row], env.object_poses()[:, :3].ravel(), atol=1e-6)
        assert abs(env.scene.table_dz) > 1e-3  # these scenes move the table, so z tells its height
    # Other views: the objects elsewhere, and the picture changes with them.
    assert np.abs(xy[1] - xy[0]).max() > 1e-3 and np.abs(imgs[1].astype(int) - imgs[0]).max() > 0
    tc = object_views.render_views("transfer_cube", "easy", "train", [0], views_per_scene=1, size=16)
    assert tc["mask"][0].tolist() == [True] * 3 + [False] * 3 and tc["xyz"][0, 3:].tolist() == [0.0] * 3


def test_parallel_renders_equal_serial():
    kw = dict(tasks=("transfer_cube",), mode="hard", pool="train", seeds=[7, 8, 9], views_per_scene=2, size=16,
              cameras=("cam_high", "cam_left_wrist"))
    serial = object_views.render_views_parallel(**kw, workers=1)
    parallel = object_views.render_views_parallel(**kw, workers=2)
    assert serial.keys() == parallel.keys()
    for k in serial:
        np.testing.assert_array_equal(serial[k], parallel[k], err_msg=k)
