"""The Meta-World env: seeded layouts, Meta-World's own success, upright images, Hard scenes that change
appearance only, from disjoint pools."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from priorvla_jax.sim import appearance
from priorvla_jax.sim.metaworld import env as env_lib
from priorvla_jax.sim.metaworld import experts, scenes, tasks

SIZE = 48


def make(task="drawer-open", mode="easy", pool="train", cameras=("corner",), **kw):
    return env_lib.MetaWorldEnv(env_lib.MetaWorldConfig(task=task, cameras=cameras, height=SIZE, width=SIZE,
                                                        scene=scenes.SceneConfig(mode=mode, pool=pool), **kw))


def test_seeded_resets_reproduce_and_differ():
    env, other = make(), make()
    try:
        a = env.reset(3)
        full_a = env.full_obs.copy()
        env.reset(4)
        assert np.abs(env.full_obs[4:] - full_a[4:]).max() > 0.01  # another layout (object / goal)
        b = env.reset(3)  # the same env, after another episode
        np.testing.assert_array_equal(env.full_obs, full_a)
        np.testing.assert_array_equal(a["images"]["corner"], b["images"]["corner"])
        c = other.reset(3)  # a fresh env
        np.testing.assert_array_equal(other.full_obs, full_a)
        np.testing.assert_array_equal(a["images"]["corner"], c["images"]["corner"])
    finally:
        env.close()
        other.close()


def test_request_carries_images_and_proprioception_only():
    env = make(cameras=("corner", "gripper"))
    try:
        obs = env.reset(0)
        assert set(obs) == {"state", "images", "prompt"}
        assert obs["state"].shape == (4,) and obs["state"].dtype == np.float32
        np.testing.assert_allclose(obs["state"][:3], env.data.body("hand").xpos, atol=0.02)  # the hand, not the goal
        assert {k: v.shape for k, v in obs["images"].items()} == {"corner": (3, SIZE, SIZE), "gripper": (3, SIZE, SIZE)}
        assert obs["prompt"] == tasks.prompt("drawer-open") == "Open a drawer."
    finally:
        env.close()


def test_success_is_metaworlds_own():
    """Our episode's success flag per step equals info["success"] of a separately built Meta-World env
    driven with the same actions from the same layout."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    env = make(cameras=())
    ref = ALL_V3_ENVIRONMENTS["drawer-open-v3"]()
    ref._partially_observable, ref._freeze_rand_vec, ref.seeded_rand_vec, ref._set_task_called = False, False, True, True
    ref._set_task_inner()
    try:
        env.reset(7)
        ref.seed(7)
        ref_obs, _ = ref.reset()
        np.testing.assert_allclose(env.full_obs, ref_obs)
        expert = experts.make_expert("drawer-open")
        ours, theirs = [], []
        for _ in range(150):
            a = experts.expert_action(expert, env.full_obs)
            res = env.step(a)
            _, _, _, _, info = ref.step(a)
            ours.append(res.success)
            theirs.append(bool(info["success"]))
            if res.done:
                break
        assert ours == theirs and ours[-1] and not any(ours[:-1])
        assert res.done and env.max_reward == 1
    finally:
        env.close()
        ref.close()


def test_experts_see_the_goal_at_every_step():
    """The full observation's goal (obs[36:39]) is the env's target after steps too, not only at reset (the
    cached observation space would clip it to zero), and the goal-reading experts succeed with it."""
    env = make(task="assembly", cameras=(), max_steps=200)
    try:
        env.reset(0)
        expert = experts.make_expert("assembly")
        for _ in range(3):
            env.step(experts.expert_action(expert, env.full_obs))
            np.testing.assert_allclose(env.full_obs[36:39], env._env._target_pos, atol=1e-9)
        assert np.abs(env.full_obs[36:39]).max() > 0.05
        assert experts.run_expert(env, 1).success  # assembly places the nut on a goal peg read from obs[36:39]
    finally:
        env.close()


# Every camera of env_lib.CAMERAS, as this test expects it (written out here, not read from the env): whether
# MuJoCo renders it upside down (Meta-World's corner cameras; the env turns both image axes back), and what
# "upright" means for it: "oblique" views see the scene from the side (higher things are higher in the
# image), "top-down" ones look down on the table (its far side, away from the robot, +y, is at the top).
CAMERA_VIEWS = {
    "corner": (True, "oblique"), "corner2": (True, "oblique"), "corner3": (True, "oblique"),
    "topview": (False, "top-down"), "gripper": (False, "top-down"), "behind_gripper": (False, "oblique"),
}
# Cameras that see both the background (no geom) and the floor in drawer-open's seed-0 layout.
SEE_THE_HORIZON = ("corner", "corner2")


@pytest.fixture(scope="module")
def every_camera_env():
    env = make(cameras=tuple(env_lib.CAMERAS))
    env.reset(0)
    yield env
    env.close()


def test_camera_list_is_the_one_checked():
    assert list(env_lib.CAMERAS) == list(CAMERA_VIEWS), "a camera was added or removed: classify it in CAMERA_VIEWS"


@pytest.mark.parametrize("camera", list(CAMERA_VIEWS))
def test_every_camera_is_upright(camera, every_camera_env):
    """The colour image is MuJoCo's own render of the camera, turned by 180 degrees exactly where the camera
    renders upside down; and it is upright: on segmentation renders of the same camera turned the same way,
    the geoms' heights (oblique views) or distances from the robot (top-down views) decrease down the image,
    and the background is above the floor where both are seen."""
    env = every_camera_env
    upside_down, view = CAMERA_VIEWS[camera]
    turn = (lambda image: image[::-1, ::-1]) if upside_down else (lambda image: image)
    raw = mujoco.Renderer(env.model, SIZE, SIZE)
    raw.update_scene(env.data, camera=env_lib.CAMERAS[camera])
    raw_image = raw.render()
    raw.close()
    image = env.render()[camera].transpose(1, 2, 0)
    np.testing.assert_array_equal(image, turn(raw_image))
    assert not np.array_equal(raw_image, raw_image[::-1, ::-1])  # the turn is visible at all
    np.testing.assert_array_equal(env.render_view(camera, SIZE, SIZE), image)  # videos see the same view
    seg = mujoco.Renderer(env.model, SIZE, SIZE)
    seg.enable_segmentation_rendering()
    seg.update_scene(env.data, camera=env_lib.CAMERAS[camera])
    ids = turn(seg.render()[..., 0])
    seg.close()
    rows = np.broadcast_to(np.arange(SIZE)[:, None], ids.shape)
    floor = mujoco.mj_name2id(env.model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    things = (ids >= 0) & (ids != floor)
    assert things.mean() > 0.2, f"{camera} sees too little of the scene to judge"
    # Per pixel, the world position of the geom it shows: z (height) in oblique views, y (away from the
    # robot) in top-down ones. Upright: it decreases down the image (measured: -0.65 to -0.91; -0.53, -0.81).
    axis = 2 if view == "oblique" else 1
    r = np.corrcoef(rows[things], env.data.geom_xpos[ids[things], axis])[0, 1]
    assert r < -0.4, f"{camera}: correlation of image row with the geoms' world {'yz'[axis - 1]} is {r:.2f}"
    if camera in SEE_THE_HORIZON:
        assert rows[ids == -1].mean() < SIZE / 2 < rows[ids == floor].mean(), camera


def test_hard_changes_appearance_not_physics():
    easy, hard = make(cameras=("corner",)), make(mode="hard", cameras=("corner",))
    try:
        for seed in (0, 1):  # the second Hard episode runs on a recompiled model
            a, b = easy.reset(seed), hard.reset(seed)
            assert np.abs(a["images"]["corner"].astype(int) - b["images"]["corner"]).mean() > 10
            expert = experts.make_expert("drawer-open")
            for _ in range(40):
                act = experts.expert_action(expert, easy.full_obs)
                easy.step(act)
                hard.step(act)
            np.testing.assert_array_equal(easy.full_obs, hard.full_obs)
            np.testing.assert_array_equal(easy.data.qpos, hard.data.qpos)
        assert hard.model.nbody == easy.model.nbody + len(hard.scene.distractors)
    finally:
        easy.close()
        hard.close()


def test_every_task_builds_its_hard_scene():
    """All 50 tasks (the held-out ones included: hand-insert and sweep-into have no wall) compile a Hard
    scene whose table and floor carry the Hard textures, and, where there is a wall, the wall too."""
    from priorvla_jax.sim.metaworld.env import _task_class

    scene = scenes.sample_scene(scenes.SceneConfig(mode="hard", pool="eval"), 0)
    walls = 0
    for task in tasks.all_tasks():
        model = scenes.build_model(_task_class(task)().model_name, scene)
        textured = {model.material(i).name: model.tex(int(model.mat_texid[i, 1])).name
                    for i in range(model.nmat) if model.mat_texid[i, 1] >= 0}
        assert textured.get("table_wood") == "hard_table" and textured.get("basic_floor") == "hard_floor", task
        if "wall_metal" in {model.material(i).name for i in range(model.nmat)}:
            assert textured["wall_metal"] == "hard_wall", task
            walls += 1
    assert walls == len(tasks.all_tasks()) - 2


def test_hard_scenes_draw_from_disjoint_pools():
    train = [scenes.sample_scene(scenes.SceneConfig(mode="hard", pool="train"), s) for s in range(40)]
    evals = [scenes.sample_scene(scenes.SceneConfig(mode="hard", pool="eval"), s) for s in range(40)]
    for attr in ("texture", "colour_set", "light"):
        assert not {getattr(s, attr) for s in train} & {getattr(s, attr) for s in evals}, attr
    assert not {d.shape for s in train for d in s.distractors} & {d.shape for s in evals for d in s.distractors}
    assert {s.texture for s in train} <= set(appearance.TEXTURES["train"])
    assert len({s.colour_set for s in train}) > 1 and all(1 <= len(s.distractors) <= 5 for s in train + evals)
    # A scene is a function of the seed.
    assert scenes.sample_scene(scenes.SceneConfig(mode="hard"), 5) == train[5]


def test_model_change_at_init_is_only_the_mocap_welds():
    """A Hard episode swaps in a recompiled model: Meta-World's __init__ changes the compiled model in the
    weld data only, which the swap redoes (any other change would be lost on the swap)."""
    from priorvla_jax.sim.metaworld.env import _task_class

    for task in ("drawer-open", "door-open", "plate-slide-side"):
        env = _task_class(task)()
        fresh = scenes.build_model(env.fullpath, scenes.SceneSample("easy", "train"))
        changed = [f for f in dir(fresh) if not f.startswith("_") and isinstance(getattr(fresh, f), np.ndarray)
                   and getattr(fresh, f).dtype.kind in "fi" and not np.array_equal(getattr(env.model, f), getattr(fresh, f))]
        assert changed == ["eq_data"], (task, changed)
        env.close()


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="unknown Meta-World task 'drawer-open-v3'"):
        env_lib.MetaWorldConfig(task="drawer-open-v3")
    with pytest.raises(ValueError, match="cameras"):
        env_lib.MetaWorldConfig(cameras=("corner4",))
    with pytest.raises(ValueError, match="max_steps"):
        env_lib.MetaWorldConfig(max_steps=501)
    env = make(cameras=())
    with pytest.raises(RuntimeError, match="before reset"):
        env.step(np.zeros(4))
    env.reset(0)
    with pytest.raises(ValueError, match=r"finite \[4\]"):
        env.step(np.zeros(14))
    env.close()


def test_base_tasks_are_ml45_train_tasks():
    split = tasks.ml45_split()
    assert len(split["train"]) == 45 and len(split["test"]) == 5
    assert set(tasks.BASE_TASKS) <= set(split["train"]) and not set(tasks.BASE_TASKS) & set(split["test"])
    assert len(tasks.BASE_TASKS) >= 20
