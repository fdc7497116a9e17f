"""PriorVLA's structural guarantees (docs/architecture.md), on a tiny float32 config with depth 2 and
non-degenerate parameters."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from priorvla_jax.models import model_configs, priorvla, tree_paths
from priorvla_jax.models import token_groups as tg
from priorvla_jax.tiny_checkpoint import nondegenerate

TOL = 1e-5


@dataclasses.dataclass
class Setup:
    model: priorvla.PriorVLA
    pi05_params: dict
    params: dict
    obs: object
    x_t: jax.Array
    time: jax.Array

    @property
    def base(self):
        return self.model.config.base


@pytest.fixture(scope="module")
def s(make_observation):
    base = model_configs.get_model_config("pi05_tiny")
    assert base.vlm.depth >= 2
    model = priorvla.PriorVLA(priorvla.PriorVLAConfig(base=base, n_sq=4, n_mq=3, n_aq=2))
    pi05_params = nondegenerate(jax.jit(model.pi05.init)(jax.random.key(0)), seed=1)
    params = model.init_from_pi05(pi05_params, jax.random.key(2))
    obs = make_observation(base, batch=2, seed=0, masked_camera="right_wrist_0_rgb")
    x_t = jax.random.normal(jax.random.key(3), (2, base.action_horizon, base.action_dim))
    return Setup(model, pi05_params, params, obs, x_t, jnp.array([0.3, 0.8], jnp.float32))


def _redraw(params, names, seed, scale=1.0):
    """Copy of params with the named top-level tables redrawn N(0, scale^2)."""
    params = dict(params)
    for i, name in enumerate(names):
        params[name] = scale * jax.random.normal(jax.random.key(seed * 10 + i), params[name].shape)
    return params


def _perturb_adaptation_expert(params, seed):
    """The AE after some training: every `_2` leaf moved, so it no longer equals the PE."""
    flat = tree_paths.flatten(params)
    rng = np.random.default_rng(seed)
    out = {
        p: (np.asarray(v) + 0.05 * rng.standard_normal(v.shape).astype(np.float32)) if "_2" in p else v
        for p, v in flat.items()
    }
    return tree_paths.unflatten(out)


def _valid_obs_rows(s):
    cams = s.base.camera_keys
    n = s.base.tokens_per_image
    img = np.repeat(np.stack([s.obs.image_masks[k] for k in cams], 1), n, 1)
    return np.concatenate([img, s.obs.tokenized_prompt_mask], 1)  # [B, P]


def _forward_layers(model, params, s):
    return jax.jit(lambda p: model.forward(p, s.obs, s.x_t, s.time, collect_hidden=True))(params)


# --- the table and the mask --------------------------------------------------------------------------------


def test_group_table_is_the_design_table(s):
    table = s.model.groups
    assert table.names == ("OBS", "SQ", "N1", "MQ", "AQ", "N2")
    assert [g.expert for g in table.groups] == [0, 0, 1, 1, 2, 2]
    attends = {g.name: set(g.attends) for g in table.groups}
    assert attends == {
        "OBS": {"OBS"},
        "SQ": {"OBS", "SQ"},
        "N1": {"OBS", "N1"},
        "MQ": {"N1", "MQ"},
        "AQ": {"OBS", "SQ", "MQ", "AQ", "N2"},
        "N2": {"OBS", "SQ", "MQ", "AQ", "N2"},
    }


def test_positions_follow_the_design(s):
    layout = tg.make_layout(s.model.groups, s.model.lengths)
    valid = _valid_obs_rows(s)
    pos = np.asarray(tg.positions(layout, valid))
    h = s.base.action_horizon
    for b in range(2):
        p = valid[b].sum()
        np.testing.assert_array_equal(pos[b, layout.span("OBS")], np.cumsum(valid[b]) - 1)
        np.testing.assert_array_equal(pos[b, layout.span("SQ")], p + np.arange(4))
        np.testing.assert_array_equal(pos[b, layout.span("N1")], p + np.arange(h))
        np.testing.assert_array_equal(pos[b, layout.span("N2")], p + np.arange(h))
        np.testing.assert_array_equal(pos[b, layout.span("MQ")], p + h + np.arange(3))
        np.testing.assert_array_equal(pos[b, layout.span("AQ")], p + h + np.arange(2))


def test_attention_probabilities_match_the_table_at_every_layer(s):
    """For every valid query row: exactly zero probability on blocked group pairs, non-zero on allowed."""
    inter = _forward_layers(s.model, s.params, s)["intermediates"]
    probs = np.asarray(inter["attn_probs"])  # [L, B, K, G, T, S]
    layout = tg.make_layout(s.model.groups, s.model.lengths)
    ids = layout.group_ids()
    allowed = s.model.groups.group_mask()
    obs_valid = _valid_obs_rows(s)
    valid = np.concatenate([obs_valid, np.ones((2, layout.num_tokens - obs_valid.shape[1]), bool)], 1)
    names = s.model.groups.names
    checked = 0
    for qg in range(len(names)):
        for kg in range(len(names)):
            for b in range(2):
                rows = (ids == qg) & valid[b]
                cols = (ids == kg) & valid[b]
                block = probs[:, b][..., rows, :][..., cols]  # [L, K, G, rows, cols]
                if allowed[qg, kg]:
                    mass = block.sum(-1)
                    assert (mass > 0).all(), f"{names[qg]} -> {names[kg]} should be attended"
                else:
                    assert (block == 0).all(), f"{names[qg]} -> {names[kg]} must be blocked"
                checked += 1
    assert checked == 2 * len(names) ** 2


# --- preservation -----------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_prior_expert_hidden_states_equal_pi05_at_every_layer(s, seed):
    ref = jax.jit(lambda p: s.model.pi05.forward(p, s.obs, s.x_t, s.time, collect_hidden=True))(s.pi05_params)
    params = _perturb_adaptation_expert(_redraw(s.params, ["scene_queries", "motor_queries", "action_queries"], seed), seed)
    out = _forward_layers(s.model, params, s)
    n1 = np.asarray(out["intermediates"]["hidden"]["N1"])  # [L, B, H, D]
    act = np.asarray(ref["layers"]["ACT"])
    assert n1.shape == act.shape and n1.shape[0] == s.base.action_expert.depth
    assert np.max(np.abs(n1 - act)) <= TOL
    assert np.max(np.abs(np.asarray(out["hidden"]["N1"]) - np.asarray(ref["suffix_out"]))) <= TOL
    # The queries did change something: the AE's velocity differs between draws.
    other = _forward_layers(s.model, _redraw(params, ["motor_queries"], seed + 7), s)
    assert np.max(np.abs(np.asarray(other["v_t"]) - np.asarray(out["v_t"]))) > 1e-3


def test_prior_expert_preserved_in_bfloat16(s):
    base16 = dataclasses.replace(s.base, dtype="bfloat16")
    model = priorvla.PriorVLA(dataclasses.replace(s.model.config, base=base16))
    params = _redraw(s.params, ["scene_queries", "motor_queries", "action_queries"], 5)
    ref = jax.jit(lambda p: model.pi05.forward(p, s.obs, s.x_t, s.time, collect_hidden=True))(s.pi05_params)
    out = _forward_layers(model, params, s)
    n1 = np.asarray(out["intermediates"]["hidden"]["N1"], np.float32)
    act = np.asarray(ref["layers"]["ACT"], np.float32)
    assert out["intermediates"]["hidden"]["N1"].dtype == jnp.bfloat16
    # Same bf16 operations on the same rows; only reduction order over (exactly zero) masked keys can
    # differ, so a few bf16 ulps (2^-8 relative) at most.
    np.testing.assert_allclose(n1, act, atol=0.03, rtol=0.02)


def test_obs_hidden_states_do_not_depend_on_scene_queries(s):
    a = _forward_layers(s.model, s.params, s)["intermediates"]["hidden"]["OBS"]
    b = _forward_layers(s.model, _redraw(s.params, ["scene_queries"], 3), s)["intermediates"]["hidden"]["OBS"]
    valid = _valid_obs_rows(s)
    a, b = np.asarray(a)[:, valid], np.asarray(b)[:, valid]
    np.testing.assert_array_equal(a, b)
    ref = jax.jit(lambda p: s.model.pi05.forward(p, s.obs, s.x_t, s.time, collect_hidden=True))(s.pi05_params)
    assert np.max(np.abs(a - np.asarray(ref["layers"]["OBS"])[:, valid])) <= TOL


def test_reduction_to_pi05_without_queries(s):
    cfg = priorvla.PriorVLAConfig(base=s.base, n_sq=0, n_mq=0, n_aq=0)
    model = priorvla.PriorVLA(cfg)
    assert model.groups.names == ("OBS", "N2")  # nothing reads the PE, so it is not run
    params = model.init_from_pi05(s.pi05_params, jax.random.key(0))
    v = jax.jit(lambda p: model.forward(p, s.obs, s.x_t, s.time)["v_t"])(params)
    ref = jax.jit(lambda p: model.pi05.forward(p, s.obs, s.x_t, s.time)["v_t"])(s.pi05_params)
    assert np.max(np.abs(np.asarray(v) - np.asarray(ref))) <= TOL
    sample = jax.jit(lambda p: model.sample_actions(p, None, s.obs, num_steps=3, noise=s.x_t))(params)
    ref_sample = jax.jit(lambda p: model.pi05.sample_actions(p, None, s.obs, num_steps=3, noise=s.x_t))(s.pi05_params)
    assert np.max(np.abs(np.asarray(sample) - np.asarray(ref_sample))) <= TOL


# --- gradients: blocked paths exactly zero, allowed paths non-zero -----------------------------------------


def _pe_paths(params):
    return [p for p in tree_paths.flatten(params) if priorvla.is_prior_expert_path(p)]


def _max_abs(tree):
    return max(float(jnp.max(jnp.abs(x))) for x in jax.tree.leaves(tree))


def _joint(model, params, s, override=None):
    prefix, obs_valid = model.embed_prefix(params, s.obs)
    step, conds = model.embed_step(params, s.x_t, s.time)
    step = {**step, **(override or {})}
    final, _ = model.transformer(params, prefix, step, obs_valid, conds)
    return final, obs_valid


def test_prior_expert_outputs_get_no_gradient_from_queries(s):
    w = jax.random.normal(jax.random.key(9), (2, s.base.action_horizon, s.base.action_expert.width))

    def n1_readout(queries):
        final, _ = _joint(s.model, {**s.params, **queries}, s)
        return jnp.sum(final["N1"] * w)

    queries = {k: s.params[k] for k in ("scene_queries", "motor_queries", "action_queries")}
    grads = jax.jit(jax.grad(n1_readout))(queries)
    for name, g in grads.items():
        assert not np.any(np.asarray(g)), name


def test_valid_obs_outputs_get_no_gradient_from_scene_queries(s):
    valid = _valid_obs_rows(s)

    def obs_readout(sq):
        final, _ = _joint(s.model, {**s.params, "scene_queries": sq}, s)
        return jnp.sum(jnp.where(valid[..., None], final["OBS"], 0.0) ** 2)

    g = jax.jit(jax.grad(obs_readout))(s.params["scene_queries"])
    assert not np.any(np.asarray(g))


def _velocity_fn(model, s):
    def velocity(params, n1_tokens=None):
        override = None if n1_tokens is None else {"N1": n1_tokens}
        final, _ = _joint(model, params, s, override)
        return jnp.sum(model.velocity_from_hidden(params, final["N2"]) ** 2)

    return velocity


def test_without_motor_queries_the_velocity_ignores_the_prior_expert(s):
    # The full table minus MQ, with N1 still run: the AE must not read raw N1.
    table = priorvla.priorvla_groups(s.base.action_horizon).without("MQ")
    cfg = dataclasses.replace(s.model.config, n_mq=0)
    forced = priorvla.PriorVLA(cfg, groups=table)
    assert "N1" in forced.groups.names
    params = {k: v for k, v in s.params.items() if k != "motor_queries"}
    velocity = _velocity_fn(forced, s)
    n1 = s.model.embed_step(s.params, s.x_t, s.time)[0]["N1"]
    g_params, g_tokens = jax.jit(jax.grad(velocity, argnums=(0, 1)))(params, n1)
    assert not np.any(np.asarray(g_tokens))
    g_params = tree_paths.flatten(g_params)
    for p in _pe_paths(params):
        assert not np.any(np.asarray(g_params[p])), p
    # The default w/o-MQ model does not run the PE at all.
    default = priorvla.PriorVLA(cfg)
    assert all(g.expert != priorvla.PE for g in default.groups.groups)
    g_default = tree_paths.flatten(jax.jit(jax.grad(_velocity_fn(default, s)))(params))
    assert not any(np.any(np.asarray(g_default[p])) for p in _pe_paths(params))


def test_allowed_paths_carry_gradient(s):
    velocity = _velocity_fn(s.model, s)
    n1 = s.model.embed_step(s.params, s.x_t, s.time)[0]["N1"]
    grads, g_tokens = jax.jit(jax.grad(velocity, argnums=(0, 1)))(s.params, n1)
    assert _max_abs(g_tokens) > 1e-6  # through MQ
    for name in ("scene_queries", "motor_queries", "action_queries"):
        assert _max_abs(grads[name]) > 1e-6, name


def test_prior_expert_output_head_is_on_no_path(s):
    """`final_norm_1` and `action_out_proj` (the PE's decoder) get structurally zero gradient from the
    loss, and zero forward-mode tangent through the sampler; the AE's head does get both."""
    actions = jax.random.uniform(jax.random.key(4), s.x_t.shape, minval=-1, maxval=1)
    loss = lambda p: jnp.mean(s.model.compute_loss(p, jax.random.key(5), s.obs, actions))
    grads = jax.jit(jax.grad(loss))(s.params)
    assert not np.any(np.asarray(grads["action_out_proj"]["kernel"]))
    assert not np.any(np.asarray(grads["action_out_proj"]["bias"]))
    for leaf in jax.tree.leaves(grads["PaliGemma"]["llm"]["final_norm_1"]):
        assert not np.any(np.asarray(leaf))
    assert _max_abs(grads["action_out_proj_2"]) > 1e-6

    def sampled_tangent(names):
        def f(sub):
            p = {**s.params, **{k: sub[k] for k in sub if k in s.params}}
            if "final_norm_1" in sub:
                llm = {**s.params["PaliGemma"]["llm"], "final_norm_1": sub["final_norm_1"]}
                p["PaliGemma"] = {**s.params["PaliGemma"], "llm": llm}
            return s.model.sample_actions(p, None, s.obs, num_steps=2, noise=s.x_t)

        primal = {n: (s.params["PaliGemma"]["llm"][n] if n == "final_norm_1" else s.params[n]) for n in names}
        tangent = jax.tree.map(jnp.ones_like, primal)
        return np.asarray(jax.jit(lambda a, b: jax.jvp(f, (a,), (b,))[1])(primal, tangent))

    assert not np.any(sampled_tangent(["action_out_proj", "final_norm_1"]))
    assert np.max(np.abs(sampled_tangent(["action_out_proj_2"]))) > 1e-6


# --- sampling and initialisation --------------------------------------------------------------------------


def test_cached_sampling_equals_recomputation(s):
    params = _perturb_adaptation_expert(s.params, 1)
    a = jax.jit(lambda p: s.model.sample_actions(p, None, s.obs, num_steps=4, noise=s.x_t))(params)
    b = jax.jit(lambda p: s.model.sample_actions_uncached(p, None, s.obs, num_steps=4, noise=s.x_t))(params)
    assert np.max(np.abs(np.asarray(b) - np.asarray(s.x_t))) > 0.1
    assert np.max(np.abs(np.asarray(a) - np.asarray(b))) <= TOL


def test_init_from_pi05(s):
    flat, base = tree_paths.flatten(s.params), tree_paths.flatten(s.pi05_params)
    for p, v in base.items():
        np.testing.assert_array_equal(np.asarray(flat[p]), np.asarray(v), err_msg=p)  # PE and VLM untouched
    pe = _pe_paths(s.params)
    assert len(pe) > 10
    for p in pe:
        np.testing.assert_array_equal(np.asarray(flat[priorvla._as_adaptation_path(p)]), np.asarray(flat[p]))
    assert set(flat) - set(base) == {priorvla._as_adaptation_path(p) for p in pe} | {
        "scene_queries", "motor_queries", "action_queries"
    }
    assert flat["scene_queries"].shape == (4, s.base.vlm.width)
    assert flat["motor_queries"].shape == (3, s.base.action_expert.width)
    assert flat["action_queries"].shape == (2, s.base.action_expert.width)
    big = priorvla.PriorVLA(priorvla.PriorVLAConfig(base=s.base, n_sq=256)).init_from_pi05(s.pi05_params, jax.random.key(1))
    assert abs(float(jnp.std(big["scene_queries"])) - priorvla.QUERY_STDDEV) < 0.002


def _mq_output(model, params, s, x_t):
    return np.asarray(jax.jit(lambda p, x: model.forward(p, s.obs, x, s.time)["hidden"]["MQ"])(params, x_t))


@pytest.mark.parametrize("pretrained", ["nondegenerate", "fresh"])
def test_random_prior_expert_computes_something(s, pretrained):
    """Random PE (docs/architecture.md, "Parameters"): every PE leaf re-drawn N(mean, std^2) of the leaf it replaces (a leaf with
    nothing to match, e.g. a fresh base's zero adaRMS kernels, gets a fan-in scaled draw), so the frozen
    random branch is not the identity: MQ's output depends on x_t, as it does with the pretrained PE."""
    pi05_params = s.pi05_params if pretrained == "nondegenerate" else jax.jit(s.model.pi05.init)(jax.random.key(0))
    cfg = priorvla.PriorVLAConfig(base=s.base, n_sq=4, n_mq=3, n_aq=2, prior_expert="random", random_pe_seed=7)
    model = priorvla.PriorVLA(cfg)
    rnd = tree_paths.flatten(model.init_from_pi05(pi05_params, jax.random.key(2)))
    base = tree_paths.flatten(pi05_params)
    pe = [p for p in base if priorvla.is_prior_expert_path(p)]
    assert any("Dense_0/kernel" in p for p in pe)  # the adaRMS modulation is among them
    for p in pe:
        x, ref = np.asarray(rnd[p], np.float64), np.asarray(base[p], np.float64)
        assert x.shape == ref.shape and not np.any(x == ref), p  # every element re-drawn
        np.testing.assert_array_equal(np.asarray(rnd[priorvla._as_adaptation_path(p)]), base[p])  # AE = a copy
        if ref.std() > 0 and x.size >= 256:  # moments of the leaf it replaces (5 standard errors / 15%)
            assert abs(x.mean() - ref.mean()) < 5 * ref.std() / np.sqrt(x.size), p
            assert abs(x.std() / ref.std() - 1) < 0.15, p
        if "Dense_0/kernel" in p:  # non-zero gates of a sensible scale: at least LeCun's 1/sqrt(fan_in)/2
            assert x.std() > (ref.std() if ref.std() > 0 else 0.5 / np.sqrt(x.shape[-2])) * 0.85, p
    for p in set(base) - set(pe):
        np.testing.assert_array_equal(np.asarray(rnd[p]), base[p], err_msg=p)  # nothing else is touched
    again = tree_paths.flatten(model.init_from_pi05(pi05_params, jax.random.key(3)))
    for p in pe:  # a function of random_pe_seed (not of the query key)
        np.testing.assert_array_equal(np.asarray(again[p]), np.asarray(rnd[p]))

    params = tree_paths.unflatten(rnd)
    x_t2 = jax.random.normal(jax.random.key(11), s.x_t.shape)
    mq1, mq2 = _mq_output(model, params, s, s.x_t), _mq_output(model, params, s, x_t2)
    assert np.max(np.abs(mq1 - mq2)) > 1e-2 * np.max(np.abs(mq1)), "MQ ignores x_t: the random PE is inert"
    if pretrained == "nondegenerate":
        pm1, pm2 = _mq_output(s.model, s.params, s, s.x_t), _mq_output(s.model, s.params, s, x_t2)
        assert np.max(np.abs(pm1 - pm2)) > 1e-2 * np.max(np.abs(pm1))  # as with the pretrained PE
        assert np.max(np.abs(mq1 - pm1)) > 1e-2 * np.max(np.abs(pm1))  # but it is another function


def test_absent_prior_expert(s):
    none_cfg = priorvla.PriorVLAConfig(base=s.base, n_sq=4, n_mq=0, n_aq=2, prior_expert="none")
    none_model = priorvla.PriorVLA(none_cfg)
    none = tree_paths.flatten(none_model.init_from_pi05(s.pi05_params, jax.random.key(2)))
    assert not _pe_paths(tree_paths.unflatten(none))
    assert "action_in_proj_2/kernel" in none and "PaliGemma/llm/layers/attn/q_einsum_2/w" in none
    with pytest.raises(ValueError, match="n_mq=0"):
        priorvla.PriorVLAConfig(base=s.base, prior_expert="none")
