"""Variants: full-size parameter counts (jax.eval_shape) and every ablation running on a tiny config."""

from __future__ import annotations

import jax
import numpy as np
import pytest

from priorvla_jax import summary
from priorvla_jax.models import configs
from priorvla_jax.models import param_labels
from priorvla_jax.models import variants

PRIORVLA_TRAINED = {"vision", "adaptation_expert", "adaptation_projections", "scene_queries", "motor_queries", "action_queries"}
# Trainable reporting groups per variant, as the paper describes them (Table 4, Appendix Table 11).
EXPECTED_TRAINABLE = {
    "priorvla": PRIORVLA_TRAINED,
    "priorvla_no_pe": PRIORVLA_TRAINED - {"motor_queries"},
    "priorvla_random_pe": PRIORVLA_TRAINED,
    "priorvla_trainable_pe": PRIORVLA_TRAINED | {"prior_expert", "prior_projections"},
    "priorvla_no_sq": PRIORVLA_TRAINED - {"scene_queries"},
    "priorvla_no_mq": PRIORVLA_TRAINED - {"motor_queries"},
    "priorvla_no_aq": PRIORVLA_TRAINED - {"action_queries"},
    "priorvla_no_queries": PRIORVLA_TRAINED - {"scene_queries", "motor_queries", "action_queries"},
    "priorvla_frozen_vit": PRIORVLA_TRAINED - {"vision"},
    "pi05_full": {"vision", "vlm", "action_expert", "projections"},
    "pi05_lora": {"vision", "projections", "lora"},
}


def test_every_variant_has_an_expected_trainable_set():
    assert set(EXPECTED_TRAINABLE) == set(variants.VARIANTS)


def _within(n, target, rel=0.01):
    return abs(n - target) <= rel * target


def test_full_size_counts():
    base = configs.get_model_config("pi05")
    _, _, priorvla = summary.variant_counts("priorvla", base)
    _, _, trainable_pe = summary.variant_counts("priorvla_trainable_pe", base)
    _, full_total, full_ft = summary.variant_counts("pi05_full", base)
    assert _within(priorvla, 845.0e6), priorvla
    assert _within(trainable_pe, 1275.1e6), trainable_pe
    assert full_ft == full_total == 3_353_433_872
    assert abs(priorvla / full_ft - 0.25) <= 0.01


@pytest.mark.parametrize("name", sorted(variants.VARIANTS))
def test_full_size_labels_and_trainable_set(name):
    spec = variants.get_variant(name, configs.get_model_config("pi05"))
    by_label = param_labels.count_by(spec, param_labels.build_model(spec).param_shapes())
    trainable = {label.report for label in by_label if label.optimizer != "frozen"}
    assert trainable == EXPECTED_TRAINABLE[name]
    for label in by_label:
        assert label.optimizer in param_labels.OPTIMIZER_GROUPS
        if label.report in ("scene_queries", "motor_queries", "action_queries"):
            assert label.optimizer == label.report  # queries have their own learning-rate groups
    if name == "priorvla_no_pe":
        assert not {"prior_expert", "prior_projections", "motor_queries"} & {l.report for l in by_label}


@pytest.mark.parametrize("name", sorted(variants.VARIANTS))
def test_tiny_variant_runs(name, make_observation):
    base = configs.get_model_config("pi05_tiny")
    spec = variants.get_variant(name, base)
    model = param_labels.build_model(spec)
    params = jax.jit(model.init)(jax.random.key(0))
    obs = make_observation(base, batch=1, seed=1)
    actions = jax.random.uniform(jax.random.key(1), (1, base.action_horizon, base.action_dim), minval=-1, maxval=1)
    loss = jax.jit(model.compute_loss)(params, jax.random.key(2), obs, actions)
    assert loss.shape == (1, base.action_horizon) and np.isfinite(np.asarray(loss)).all()
    sample = jax.jit(model.sample_actions, static_argnames="num_steps")(params, jax.random.key(3), obs, num_steps=2)
    assert sample.shape == (1, base.action_horizon, base.action_dim) and np.isfinite(np.asarray(sample)).all()
    labels = param_labels.param_labels(spec, params)
    assert jax.tree.structure(labels, is_leaf=lambda x: isinstance(x, param_labels.Label)) == jax.tree.structure(params)
    trainable = {label.report for label in param_labels.count_by(spec, params) if label.optimizer != "frozen"}
    assert trainable == EXPECTED_TRAINABLE[name]


def test_unknown_variant_names_the_closest():
    with pytest.raises(KeyError, match="priorvla_no_sq"):
        variants.get_variant("priorvla_nosq", configs.get_model_config("pi05_tiny"))


def test_summary_all_variants(capsys):
    summary.main("pi05", all_variants=True)
    out = capsys.readouterr().out
    assert "845,000,464" in out and "25.2%" in out and "1,275,098,928" in out
