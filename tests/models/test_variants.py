"""Variants: full-size parameter counts (jax.eval_shape) and every ablation running on a tiny config."""

from __future__ import annotations

import dataclasses
import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from priorvla_jax import summary
from priorvla_jax.models import model_configs, param_labels, specs, tree_paths, variants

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


def _openpi_groups(pi05_fixture_dir) -> dict[str, int]:
    """Parameter counts of openpi's full-size pi0.5 listing, by group, and of the LoRA factors openpi adds
    (rank 16 on the VLM, 32 on the action expert, on every einsum weight's last two axes)."""
    listing = json.loads((pi05_fixture_dir / "pi05_base_param_shapes.json").read_text())
    counts = dict.fromkeys(("vision", "vlm", "expert", "projections", "lora"), 0)
    for entry in listing["params"]:
        path, shape = entry["path"], tuple(entry["shape"])
        parts = path.split("/")
        n = math.prod(shape)
        if parts[:2] == ["PaliGemma", "img"]:
            counts["vision"] += n
        elif parts[:2] == ["PaliGemma", "llm"]:
            expert = any(p.endswith("_1") for p in parts[2:])
            counts["expert" if expert else "vlm"] += n
            is_einsum = parts[-1] == "w" or parts[-1] in ("gating_einsum", "linear")
            if is_einsum and "layers" in parts:
                r = 32 if expert else 16
                counts["lora"] += math.prod(shape[:-1]) * r + math.prod(shape[:-2]) * r * shape[-1]
        else:
            counts["projections"] += n
    assert sum(counts.values()) - counts["lora"] == listing["totals"]["overall"] == 3_353_433_872
    return counts


def _expected_counts(name: str, c: dict[str, int]) -> dict[tuple[str, bool], int]:
    """{(reporting group, trainable): count} of a full-size variant (docs/architecture.md, "Parameters"), from openpi's listing."""
    if name == "pi05_full":
        return {("vision", True): c["vision"], ("vlm", True): c["vlm"], ("action_expert", True): c["expert"],
                ("projections", True): c["projections"]}
    if name == "pi05_lora":
        return {("vision", True): c["vision"], ("vlm", False): c["vlm"], ("action_expert", False): c["expert"],
                ("projections", True): c["projections"], ("lora", True): c["lora"]}
    spec = variants.get_variant(name, model_configs.get_model_config("pi05"))
    out = {("vision", spec.trainable_vision): c["vision"], ("vlm", False): c["vlm"],
           ("adaptation_expert", True): c["expert"], ("adaptation_projections", True): c["projections"]}
    if spec.prior_expert != "none":
        out[("prior_expert", spec.trainable_prior_expert)] = c["expert"]
        out[("prior_projections", spec.trainable_prior_expert)] = c["projections"]
    for group, n, width in (("scene_queries", spec.n_sq, 2048), ("motor_queries", spec.n_mq, 1024),
                            ("action_queries", spec.n_aq, 1024)):
        if n:
            out[(group, True)] = n * width
    return out


@pytest.mark.parametrize("name", sorted(variants.VARIANTS))
def test_full_size_counts_are_exact_per_group(name, pi05_fixture_dir):
    spec = variants.get_variant(name, model_configs.get_model_config("pi05"))
    by_label = param_labels.count_by(spec, specs.build_model(spec).param_shapes())
    got = {(label.report, label.optimizer != "frozen"): n for label, n in by_label.items()}
    assert got == _expected_counts(name, _openpi_groups(pi05_fixture_dir))


def test_full_size_headline_counts(pi05_fixture_dir):
    c = _openpi_groups(pi05_fixture_dir)
    trainable = lambda name: sum(n for (_, t), n in _expected_counts(name, c).items() if t)  # noqa: E731
    assert trainable("priorvla") == summary.variant_counts("priorvla", model_configs.get_model_config("pi05"))[2] == 845_000_464
    assert trainable("priorvla_trainable_pe") == 1_275_098_928
    assert trainable("pi05_full") == 3_353_433_872
    assert round(100 * trainable("priorvla") / trainable("pi05_full"), 1) == 25.2


@pytest.mark.parametrize("name", sorted(variants.VARIANTS))
def test_full_size_labels_and_trainable_set(name):
    spec = variants.get_variant(name, model_configs.get_model_config("pi05"))
    by_label = param_labels.count_by(spec, specs.build_model(spec).param_shapes())
    trainable = {label.report for label in by_label if label.optimizer != "frozen"}
    assert trainable == EXPECTED_TRAINABLE[name]
    for label in by_label:
        assert label.optimizer in param_labels.OPTIMIZER_GROUPS
        if label.report in ("scene_queries", "motor_queries", "action_queries"):
            assert label.optimizer == label.report  # queries have their own learning-rate groups
    if name == "priorvla_no_pe":
        assert not {"prior_expert", "prior_projections", "motor_queries"} & {label.report for label in by_label}


# Reporting groups whose parameters exist but are on no path to v_t: without Motor Queries nothing reads
# the PE, so it is not run at all.
INERT = {"priorvla_no_mq": {"prior_expert", "prior_projections"}, "priorvla_no_queries": {"prior_expert", "prior_projections"}}


@pytest.fixture(scope="module")
def tiny_superset():
    """Non-degenerate parameters of the full tiny PriorVLA: every other variant's tree but LoRA's is a
    subset of it (one init instead of eleven)."""
    from priorvla_jax.tiny_checkpoint import nondegenerate

    model = specs.build_model(variants.get_variant("priorvla", model_configs.get_model_config("pi05_tiny")))
    return tree_paths.flatten(nondegenerate(jax.jit(model.init)(jax.random.key(0)), seed=1))


@pytest.mark.parametrize("name", sorted(variants.VARIANTS))
def test_tiny_variant_behaviour(name, make_observation, tiny_superset):
    """On non-degenerate parameters (depth 2): the loss has a non-zero gradient in exactly the groups the
    variant routes to v_t (inert ones, e.g. the PE without Motor Queries, get exactly zero: it is not run),
    exactly the expected groups train (e.g. Frozen ViT: SigLIP is on the path but frozen), and sampling is
    finite."""
    from priorvla_jax.tiny_checkpoint import nondegenerate
    from priorvla_jax.training import state as state_lib

    base = model_configs.get_model_config("pi05_tiny")
    assert base.vlm.depth >= 2
    spec = variants.get_variant(name, base)
    model = specs.build_model(spec)
    shapes = tree_paths.flatten(model.param_shapes())
    if all(p in tiny_superset for p in shapes):
        params = tree_paths.unflatten({p: tiny_superset[p] for p in shapes})
    else:  # LoRA factors
        params = nondegenerate(jax.jit(model.init)(jax.random.key(0)), seed=1)
    assert {p: tuple(np.shape(x)) for p, x in tree_paths.flatten(params).items()} == {
        p: tuple(x.shape) for p, x in shapes.items()}
    obs = make_observation(base, batch=2, seed=1)
    actions = jax.random.uniform(jax.random.key(2), (2, base.action_horizon, base.action_dim), minval=-1, maxval=1)
    labels = {p: param_labels.label_path(spec, p) for p in shapes}

    loss = lambda p: jnp.mean(model.compute_loss(p, jax.random.key(3), obs, actions))  # noqa: E731
    value, grads = jax.jit(jax.value_and_grad(loss))(params)
    assert np.isfinite(float(value))
    on_path = {labels[p].report for p, g in tree_paths.flatten(grads).items() if np.any(np.asarray(g) != 0)}
    assert on_path == {label.report for label in labels.values()} - INERT.get(name, set())
    trainable, _, _ = state_lib.split(spec, params)
    assert {labels[p].report for p in trainable} == EXPECTED_TRAINABLE[name]
    sample = jax.jit(model.sample_actions, static_argnames="num_steps")(params, jax.random.key(4), obs, num_steps=1)
    assert sample.shape == (2, base.action_horizon, base.action_dim) and np.isfinite(np.asarray(sample)).all()


def test_unknown_variant_names_the_closest():
    with pytest.raises(KeyError, match="priorvla_no_sq"):
        variants.get_variant("priorvla_nosq", model_configs.get_model_config("pi05_tiny"))


def test_summary_all_variants(capsys):
    summary.main("pi05", all_variants=True)
    out = capsys.readouterr().out
    assert "845,000,464" in out and "25.2%" in out and "1,275,098,928" in out


def test_pi05_with_frozen_vision_freezes_exactly_siglip():
    base = model_configs.get_model_config("pi05_tiny")
    full = specs.Pi05FinetuneSpec(base=base)
    frozen = dataclasses.replace(full, trainable_vision=False)
    shapes = specs.build_model(full).param_shapes()
    for path in tree_paths.flatten(shapes):
        want_frozen = path.startswith("PaliGemma/img/")
        assert (param_labels.label_path(frozen, path).optimizer == "frozen") == want_frozen, path
        assert param_labels.label_path(full, path).optimizer == "trainable", path


def test_priorvla_trainable_embedder_trains_the_prompt_rows_and_nothing_else_of_the_vlm(make_observation, tiny_superset):
    """The diagnostic adds exactly the token table to PriorVLA's trainable set, and the loss's gradient
    reaches exactly the rows of the tokens in the prompts (the other rows are never looked up)."""
    from priorvla_jax.training import state as state_lib

    base = model_configs.get_model_config("pi05_tiny")
    spec = dataclasses.replace(variants.get_variant("priorvla", base), trainable_embedder=True)
    model = specs.build_model(spec)
    shapes = tree_paths.flatten(model.param_shapes())
    params = tree_paths.unflatten({p: tiny_superset[p] for p in shapes})
    table = "PaliGemma/llm/embedder/input_embedding"
    trainable, _, _ = state_lib.split(spec, params)
    assert {param_labels.label_path(spec, p).report for p in trainable} == PRIORVLA_TRAINED | {"embedder"}
    plain = variants.get_variant("priorvla", base)
    assert [p for p in shapes if param_labels.label_path(plain, p) != param_labels.label_path(spec, p)] == [table]

    obs = make_observation(base, batch=2, seed=1)
    actions = jax.random.uniform(jax.random.key(2), (2, base.action_horizon, base.action_dim), minval=-1, maxval=1)
    loss = lambda p: jnp.mean(model.compute_loss(p, jax.random.key(3), obs, actions))  # noqa: E731
    grad = np.asarray(tree_paths.flatten(jax.jit(jax.grad(loss))(params))[table])
    used = np.unique(np.asarray(obs.tokenized_prompt)[np.asarray(obs.tokenized_prompt_mask)])
    rows_with_grad = np.flatnonzero(np.any(grad != 0, axis=1))
    assert rows_with_grad.size and set(rows_with_grad) <= set(np.unique(np.asarray(obs.tokenized_prompt)))
    assert set(used) <= set(rows_with_grad)
