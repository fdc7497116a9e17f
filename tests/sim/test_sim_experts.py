"""Hard changes the pixels, yet the scripted experts still succeed."""

import numpy as np
import pytest

from priorvla_jax.sim import experts


def test_hard_changes_pixels(make_env):
    easy, hard = make_env(), make_env(mode="hard")
    a, b = easy.reset(5), hard.reset(5)
    for cam in ("cam_high", "cam_left_wrist"):
        diff = np.abs(a["images"][cam].astype(int) - b["images"][cam].astype(int))
        assert diff.mean() > 10, cam  # backgrounds, table and light differ over much of the frame
    # The eval pool looks different from the train pool for the same seed.
    ev = make_env(mode="hard", pool="eval").reset(5)
    assert np.abs(ev["images"]["cam_high"].astype(int) - b["images"]["cam_high"].astype(int)).mean() > 5


@pytest.mark.parametrize("mode", ["easy", "hard"])
def test_transfer_cube_expert_succeeds(make_env, mode):
    env = make_env(task="transfer_cube", mode=mode, cameras=())
    for seed in (0, 1):
        ep = experts.run_expert(env, seed)
        assert ep.success, (mode, seed, ep.max_reward)
        assert ep.actions.shape == ep.states.shape == (300, 14)


@pytest.mark.parametrize("mode", ["easy", "hard"])
def test_insertion_expert_succeeds(make_env, mode):
    env = make_env(task="insertion", mode=mode, cameras=())
    # Easy seeds 4 and 6 failed open-loop (the peg caught the socket's rim); the alignment feedback fixes them.
    for seed in (0, 4, 6):
        ep = experts.run_expert(env, seed)
        assert ep.success, (mode, seed, ep.max_reward)


def test_expert_plan_is_deterministic():
    from priorvla_jax.sim import scenes

    s = scenes.sample_scene(scenes.SceneConfig(mode="hard"), 4, np.zeros((1, 2)))
    np.testing.assert_array_equal(experts.plan("transfer_cube", 4, s, 50), experts.plan("transfer_cube", 4, s, 50))
