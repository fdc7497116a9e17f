"""Seeding, request format, input checks and the disjointness of the Hard pools."""

import numpy as np
import pytest

from priorvla_jax.sim.aloha import env as env_lib
from priorvla_jax.sim.aloha import scenes


@pytest.mark.parametrize("mode", ["easy", "hard"])
def test_same_seed_same_frame_and_poses_different_seeds_differ(make_env, mode):
    env = make_env(mode=mode)
    a = env.reset(7)
    poses_a = env.object_poses()
    b = env.reset(8)
    poses_b = env.object_poses()
    a2 = env.reset(7)
    np.testing.assert_array_equal(env.object_poses(), poses_a)
    for cam in env_lib.CAMERAS:
        np.testing.assert_array_equal(a2["images"][cam], a["images"][cam])
    np.testing.assert_array_equal(a2["state"], a["state"])
    assert not np.allclose(poses_a, poses_b)
    assert not np.array_equal(a["images"]["cam_high"], b["images"]["cam_high"])
    # A fresh env (another process's view) gives the same episode too: nothing depends on global state.
    np.testing.assert_array_equal(make_env(mode=mode).reset(7)["images"]["cam_high"], a["images"]["cam_high"])


def test_request_matches_aloha_policy(make_env):
    from policies import aloha

    env = make_env(cameras=("cam_high", "cam_left_wrist"))
    req = env.reset(0)
    assert req["state"].shape == (14,) and req["state"].dtype == np.float32
    assert set(req["images"]) == {"cam_high", "cam_left_wrist"}
    assert all(v.shape == (3, 64, 64) and v.dtype == np.uint8 for v in req["images"].values())
    assert req["prompt"] == "Transfer the cube."
    sample = aloha.make_policy(adapt_to_pi=False).inputs(req)
    assert sample["image_masks"]["base_0_rgb"] and not sample["image_masks"]["right_wrist_0_rgb"]
    res = env.step(req["state"])
    assert res.reward == 0 and not res.success and not res.done and env.t == 1


def test_episode_cap_and_bad_inputs(make_env):
    env = make_env(cameras=())
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros(14))
    with pytest.raises(ValueError, match="explicit integer seed"):
        env.reset(None)
    env.reset(1)
    with pytest.raises(ValueError, match=r"\[14\]"):
        env.step(np.zeros(7))
    with pytest.raises(ValueError, match="cameras"):
        env_lib.SimConfig(cameras=("cam_low",))
    with pytest.raises(ValueError, match="task"):
        env_lib.SimConfig(task="stack")
    with pytest.raises(ValueError, match="mode"):
        scenes.SceneConfig(mode="medium")
    assert env_lib.SimConfig().max_steps == 400 and env_lib.CONTROL_DT == 0.02


def test_train_and_eval_pools_are_disjoint():
    for pools in (scenes.TEXTURES, scenes.COLOUR_SETS, scenes.LIGHTS):
        assert not set(pools["train"]) & set(pools["eval"])
    # Distractor pools do not even share a geom type.
    types = {p: {kind for kind, _ in scenes.DISTRACTOR_SHAPES[p]} for p in ("train", "eval")}
    assert not types["train"] & types["eval"]
    # Colours within colour sets are not reused across pools either.
    flat = {p: {c for s in scenes.COLOUR_SETS[p] for c in s} for p in ("train", "eval")}
    assert not flat["train"] & flat["eval"]


def test_hard_scene_sampling_rules():
    """1-5 distractors clear of the objects, |table dz| <= 3 cm, draws from the chosen pool only, a
    pure function of the seed; stat.extent / center as in the stock scene."""
    for pool in ("train", "eval"):
        cfg = scenes.SceneConfig(mode="hard", pool=pool)
        seen_counts = set()
        for seed in range(40):
            poses = env_lib.sample_object_poses("insertion", seed)
            s = scenes.sample_scene(cfg, seed, poses[:, :2])
            assert s == scenes.sample_scene(cfg, seed, poses[:, :2])
            assert 1 <= len(s.distractors) <= 5 and abs(s.table_dz) <= 0.03
            seen_counts.add(len(s.distractors))
            assert s.texture in scenes.TEXTURES[pool] and s.colour_set in scenes.COLOUR_SETS[pool]
            assert s.light in scenes.LIGHTS[pool]
            for d in s.distractors:
                assert d.shape in scenes.DISTRACTOR_SHAPES[pool]
                assert np.min(np.linalg.norm(poses[:, :2] - np.array(d.pos[:2]), axis=1)) >= 0.12
        assert len(seen_counts) >= 3
    stock = scenes.build_model("transfer_cube", "joint", scenes.SceneSample(mode="easy", pool="train"))
    cfg = scenes.SceneConfig(mode="hard")
    hard = scenes.build_model("transfer_cube", "joint", scenes.sample_scene(cfg, 3, np.zeros((1, 2))))
    assert hard.stat.extent == stock.stat.extent and np.array_equal(hard.stat.center, stock.stat.center)
    assert hard.ngeom > stock.ngeom  # distractors


def test_hard_table_height_moves_objects(make_env):
    easy, hard = make_env(cameras=()), make_env(mode="hard", cameras=())
    for seed in (0, 1, 2):
        easy.reset(seed)
        hard.reset(seed)
        dz = hard.scene.table_dz
        np.testing.assert_allclose(hard.object_poses()[:, 2] - easy.object_poses()[:, 2], dz)
        np.testing.assert_allclose(hard.object_poses()[:, :2], easy.object_poses()[:, :2])
        assert hard.model.body("table").pos[2] == pytest.approx(dz)


def test_hard_table_top_is_the_easy_table_top_moved_by_dz(make_env):
    """Hard's textured box table stands where the stock mesh table does, up to its height offset: the cube
    settles dz higher than in Easy (the box centred on the table body stood 15 mm too high)."""
    easy, hard = make_env(cameras=()), make_env(mode="hard", cameras=())
    for seed in (0, 3):
        rest = []
        for env in (easy, hard):
            obs = env.reset(seed)
            for _ in range(30):  # hold the start pose while the cube drops onto the table and settles
                env.step(obs["state"])
            rest.append(env.object_poses()[0, 2])
        assert rest[1] - rest[0] == pytest.approx(hard.scene.table_dz, abs=1e-3), (seed, rest)


def test_the_sim_prompt_with_state_fits_max_token_len_for_every_bin():
    """pi0.5's "Task: ..., State: <14 bins>;\\nAction: " prompt of either task fits the ALOHA configs'
    max_token_len for every bin value (-1..255, the range discretize_state gives any real state) and for
    random mixtures of them, so serving never meets a state whose prompt is too long."""
    from priorvla_jax.training import config as config_lib

    data = config_lib.get_config("pi05_sim_base").data
    assert data.discrete_state_input and data.max_token_len == config_lib.get_config("priorvla_sim").base.max_token_len
    tokenizer = data.make_tokenizer()
    edges = np.linspace(-1, 1, 257)
    values = np.concatenate([[-1.5], (edges[:-1] + edges[1:]) / 2, [1.5]])  # one state value per bin, -1..255
    rng = np.random.default_rng(0)
    longest = 0
    for prompt in env_lib.PROMPTS.values():
        states = [np.full(14, v) for v in values] + [rng.choice(values, 14) for _ in range(300)]
        for state in states:
            tokens, mask = tokenizer.tokenize(prompt, state)  # raises PromptTooLongError past max_token_len
            longest = max(longest, int(mask.sum()))
    assert longest <= data.max_token_len
    assert longest >= data.max_token_len - 8  # and the limit is not far above what is needed


def test_render_view_is_the_policy_camera_at_another_size(make_env):
    env = make_env(mode="hard", cameras=("cam_high",), size=64)
    obs = env.reset(3)
    # At the policy's size it is the observation's image itself.
    np.testing.assert_array_equal(env.render_view("cam_high", 64, 64), obs["images"]["cam_high"].transpose(1, 2, 0))
    big = env.render_view("cam_high", 240, 320)
    assert big.shape == (240, 320, 3) and big.dtype == np.uint8 and big.std() > 10
    wrist = env.render_view("cam_left_wrist", 240, 320)  # a camera the policy is not sent
    assert wrist.shape == (240, 320, 3) and not np.array_equal(wrist, big)
    with pytest.raises(ValueError, match="unknown camera 'cam_top'"):
        env.render_view("cam_top", 240, 320)


def test_finger_points_mirror_at_start_and_carry_the_grasped_cube(make_env):
    """The start pose is mirror-symmetric in x, and while the right gripper holds the lifted cube (reward 2),
    its finger point moves with the cube as one rigid body."""
    from priorvla_jax.sim.aloha import experts

    env = make_env(cameras=())
    env.reset(0)
    left, right = env.finger_points()
    np.testing.assert_allclose(left * [-1, 1, 1], right, atol=1e-4)  # 0.1 mm
    plan = experts.plan("transfer_cube", 0, env.scene, env.config.max_steps)
    points, cube, rewards = [], [], []
    for a in plan:
        rewards.append(env.step(a).reward)
        points.append(env.finger_points()[1])
        cube.append(env.object_poses()[0, :3])
    held = [t for t, r in enumerate(rewards) if r == 2]
    a, b = held[0], held[min(len(held) - 1, 40)]
    carried = np.linalg.norm(cube[b] - cube[a])
    assert carried > 0.1  # the cube is carried over 10 cm...
    # ...with the fingers, up to the cube's slip in the grasp (~5 mm over this carry)
    assert np.linalg.norm((points[b] - points[a]) - (cube[b] - cube[a])) < 0.05 * carried
