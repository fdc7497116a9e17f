"""The shipped simulated-ALOHA pi0.5 base (pretrained/pi05_sim_base): loads, is what made.json says, is small
enough for the repository, and has learned the scripted experts' behaviour."""

import json
import pathlib

import numpy as np
import pytest

from priorvla_jax.training import config as config_lib

REPO = pathlib.Path(__file__).parents[3]
BASE = REPO / config_lib.SIM_BASE_DIR
EVAL_SEEDS_FROM = 10_000  # scripts/evaluate.py's default seeds start here


def test_base_is_in_the_repository_and_small():
    assert (BASE / "params").is_dir(), f"the ALOHA base must ship at {BASE}"
    size = sum(p.stat().st_size for p in BASE.rglob("*") if p.is_file())
    assert size <= 25 * 2**20, f"{BASE} is {size / 2**20:.1f} MB"


def test_made_json_describes_hard_train_pool_pretraining_disjoint_from_evaluation():
    made = json.loads((BASE / "made.json").read_text())
    assert made["config"] == "pi05_sim_base"
    assert made["data"]["mode"] == "hard" and made["data"]["pool"] == "train"
    assert set(made["data"]["seeds_tried"]) == {"transfer_cube", "insertion"}
    assert all(hi < EVAL_SEEDS_FROM for _, hi in made["data"]["seeds_tried"].values())
    assert made["steps"] >= 1000 and np.isfinite(made["final_loss"])


def test_made_json_is_the_recipe_of_the_registered_config():
    """The shipped base's model is exactly the `pi05_sim_base` config's, with its prompt format and the
    demos' episode length and resolution the ALOHA configs assume."""
    import dataclasses

    from priorvla_jax.sim.aloha import scenes

    made = json.loads((BASE / "made.json").read_text())
    config = config_lib.get_config("pi05_sim_base")
    # Pi05Config.cpu_ops (the CPU train-step ops, turned on only by the trainer) is off in the config and in
    # the base (a made.json written before the field existed lacks it); every other field is the config's.
    model = json.loads(json.dumps(dataclasses.asdict(config.base)))
    assert model.pop("cpu_ops") is False and made["model"].get("cpu_ops", False) is False
    assert {k: v for k, v in made["model"].items() if k != "cpu_ops"} == model
    assert made["discrete_state_input"] is config.data.discrete_state_input is True
    assert made["data"]["image_size"] == list(config_lib.SIM_DEMO_SIZE)
    assert made["data"]["episode_steps"] == 400 and made["batch_size"] == config.loader.global_batch_size
    assert made["data"]["noise"] == config_lib.SIM_DEMO_NOISE and made["data"]["window_noise"] == config_lib.SIM_DEMO_WINDOW_NOISE
    assert made["data"]["hard_scene_revision"] == scenes.HARD_SCENE_REVISION  # demos of today's Hard scenes
    assert made["num_train_steps"] == made["steps"] == config.num_train_steps  # a finished run, not an interim export
    assert made["optimizer"] == json.loads(json.dumps(dataclasses.asdict(config.optimizer)))
    assert made["augmentation"] == {"augment": config.loader.augment, "geometric": config.loader.augment_geometric}


def test_params_restore_with_the_configs_shapes_and_norm_stats_fit_aloha():
    from priorvla_jax.models import params_io, tree_paths

    config = config_lib.get_config("pi05_sim_base")
    model = config.build_model()
    params = params_io.restore_params(BASE / "params", expected=model.param_shapes())
    assert all(np.all(np.isfinite(x)) for x in tree_paths.flatten(params).values())
    adapt = config_lib.get_config("priorvla_sim").data
    assert adapt.norm_stats_file().resolve() == BASE / "assets" / "trossen" / "norm_stats.json"
    stats = adapt.load_norm_stats()  # checks the dims against the aloha policy (14) and the quantiles
    assert stats["state"].q01.shape[-1] >= 14


@pytest.fixture(scope="module")
def base_policy():
    from priorvla_jax.serving.policy import Policy

    return Policy.from_checkpoint("pi05_sim_base", BASE, param_dtype="float32", num_steps=10)


@pytest.mark.parametrize("task", ["transfer_cube", "insertion"])
def test_base_predicts_the_experts_chunks_on_a_held_out_episode(base_policy, make_env, task):
    """On a Hard train-pool episode it never saw (seed 900), the base's chunks are far closer to the
    scripted expert's next H actions than holding the current joints still."""
    from priorvla_jax.sim.aloha import experts

    env = make_env(task=task, mode="hard", size=config_lib.SIM_DEMO_SIZE[0])
    ep = experts.run_expert(env, 900)
    assert ep.success
    horizon = base_policy.train_config.base.action_horizon
    err_model, err_hold = [], []
    for t in range(0, 350, 25):
        request = {"state": ep.states[t], "images": {c: v[t] for c, v in ep.images.items()}, "prompt": ep.prompt,
                   "noise_seed": t}
        chunk = base_policy.infer(request)["actions"]
        target = ep.actions[t:t + horizon]
        err_model.append(np.mean((chunk[:len(target)] - target) ** 2))
        err_hold.append(np.mean((np.broadcast_to(ep.states[t], target.shape) - target) ** 2))
    assert np.mean(err_model) < 0.5 * np.mean(err_hold), (np.mean(err_model), np.mean(err_hold))


def test_base_looks_where_the_cube_is_at_the_first_step(base_policy, make_env):
    """Every episode starts from the same joints, so at t = 0 only the images tell seeds apart: on Hard
    train-pool validation seeds (never demos), the base's actions 40-50 of its first chunk deviate from
    their mean over seeds the way the expert's plan does (Pearson correlation of the deviations; a blind
    policy, the same chunk for every seed but for sampling noise, scores ~0; the previous base -0.34)."""
    from priorvla_jax.sim.aloha import experts

    env = make_env(task="transfer_cube", mode="hard", size=config_lib.SIM_DEMO_SIZE[0])
    pred, expert = [], []
    for seed in range(5000, 5008):
        obs = env.reset(seed)
        expert.append(experts.plan("transfer_cube", seed, env.scene, env.config.max_steps)[40:50])
        pred.append(base_policy.infer({**obs, "noise_seed": 0})["actions"][40:50])  # the same noise for all
    dp = np.stack(pred) - np.mean(pred, axis=0)
    de = np.stack(expert) - np.mean(expert, axis=0)
    corr = float(np.sum(dp * de) / np.sqrt(np.sum(dp * dp) * np.sum(de * de)))
    assert corr > 0.5, corr
