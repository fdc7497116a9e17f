"""The shipped Meta-World pi0.5 base (pretrained/pi05_mw_base): loads, is what made.json says (the registered
config's model and recipe, ML45 train tasks only, demo seeds below the validation and evaluation seeds), tells
evaluations its settings, and solves a task closed loop on train-pool seeds."""

from __future__ import annotations

import dataclasses
import json
import pathlib

import numpy as np

from priorvla_jax.sim.metaworld import tasks
from priorvla_jax.training import config as config_lib
from priorvla_jax.training.configs import metaworld as mw_config

REPO = pathlib.Path(__file__).parents[3]
BASE = REPO / mw_config.MW_BASE_DIR
VALIDATION_SEEDS_FROM = 5_000  # train-pool seeds settings are chosen on
# A task the base solved in all 10 validation episodes (seeds 5000-5004, Easy and Hard train pool, k = 4;
# docs/metaworld_val_base_*.json). The sampler's noise seeds come from the policy's generator, so a run is
# deterministic, but an episode's outcome depends on the episodes run before it in the same policy.
CLOSED_LOOP_TASK = "plate-slide-side"
MADE = json.loads((BASE / "made.json").read_text()) if (BASE / "made.json").is_file() else None


def test_base_is_in_the_repository_and_small():
    assert (BASE / "params").is_dir() and MADE is not None, f"the Meta-World base must ship at {BASE}"
    size = sum(p.stat().st_size for p in BASE.rglob("*") if p.is_file())
    assert size <= 25 * 2**20, f"{BASE} is {size / 2**20:.1f} MB"


def test_made_json_is_the_registered_recipe_on_ml45_train_tasks():
    config = config_lib.get_config("pi05_mw_base")
    assert MADE["config"] == "pi05_mw_base"
    # Pi05Config.cpu_ops (the CPU train-step ops, turned on only by the trainer) is off in the config and in
    # the base (a made.json written before the field existed lacks it); every other field is the config's.
    model = json.loads(json.dumps(dataclasses.asdict(config.base)))
    assert model.pop("cpu_ops") is False and MADE["model"].get("cpu_ops", False) is False
    assert {k: v for k, v in MADE["model"].items() if k != "cpu_ops"} == model
    assert MADE["tasks"] == list(tasks.BASE_TASKS)
    assert set(MADE["data"]["tasks"]) <= set(tasks.ml45_split()["train"])
    assert not set(MADE["data"]["tasks"]) & set(tasks.ml45_split()["test"])  # never a held-out task
    data = MADE["data"]
    assert data["modes"] == list(mw_config.MW_DEMO_MODES) and data["pool"] == "train"
    assert data["num_episodes"] == mw_config.MW_DEMOS_PER_MODE and data["noise"] == mw_config.MW_DEMO_NOISE
    assert data["start_seed"] + 2 * data["num_episodes"] <= VALIDATION_SEEDS_FROM  # max_attempts' seeds
    assert [data["height"], data["width"]] == list(mw_config.MW_DEMO_SIZE) and data["cameras"] == list(mw_config.MW_CAMERAS)
    assert MADE["num_train_steps"] == MADE["steps"] == config.num_train_steps  # a finished run of the config
    assert MADE["optimizer"] == json.loads(json.dumps(dataclasses.asdict(config.optimizer)))
    assert MADE["batch_size"] == config.loader.global_batch_size and np.isfinite(MADE["final_loss"])
    assert MADE["evaluation"]["execute_steps"] == mw_config.MW_EXECUTE_STEPS


def test_evaluations_take_the_bases_settings():
    """The server's metadata carries made.json's evaluation settings, and an evaluation given only the
    checkpoint resolves to them."""
    from priorvla_jax.serving.policy import Policy
    from priorvla_jax.sim import evaluate as ev

    policy = Policy.from_checkpoint("pi05_mw_base", BASE, param_dtype="float32", warmup=False)
    assert policy.metadata["evaluation"] == MADE["evaluation"] and policy.metadata["policy"] == "metaworld"
    config = ev.EvalConfig(checkpoint=str(BASE)).resolved(ev.checkpoint_settings(ev.EvalConfig(checkpoint=str(BASE))))
    assert (config.benchmark, config.execute_steps, config.height, config.cameras, config.max_steps) == (
        "metaworld", MADE["evaluation"]["execute_steps"], MADE["evaluation"]["height"],
        tuple(MADE["evaluation"]["cameras"]), MADE["evaluation"]["max_steps"])
    assert config.tasks == tasks.BASE_TASKS and config.policy_config == "pi05_mw_base"


def test_base_solves_a_task_closed_loop_on_train_pool_seeds(tmp_path):
    from priorvla_jax.sim import evaluate as ev

    config = ev.EvalConfig(checkpoint=str(BASE), out_dir=str(tmp_path), tasks=(CLOSED_LOOP_TASK,), modes=("easy",),
                           seeds=(VALIDATION_SEEDS_FROM, VALIDATION_SEEDS_FROM + 1))
    results = ev.evaluate(config, log=lambda _: None)
    assert [e["success"] for e in results["episodes"]] == [True, True], results["episodes"]
    # Both at once (one batched model call per round, the same noise seeds) solves them too; their records
    # may differ from one at a time by a step (batched float32 sums round differently, docs/metaworld.md).
    both = ev.evaluate(dataclasses.replace(config, out_dir=str(tmp_path / "both"), num_envs=2), log=lambda _: None)
    assert [(e["seed"], e["success"]) for e in both["episodes"]] == [(e["seed"], True) for e in results["episodes"]]
