"""Pieces of the multi-expert Gemma against independent numpy computations."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from priorvla_jax.models import gemma
from priorvla_jax.models import lora as lora_lib


def _rope_reference(x, pos, max_wavelength=10_000.0):
    """float64 numpy RoPE, split-halves convention."""
    x = np.asarray(x, np.float64)
    h = x.shape[-1] // 2
    inv = max_wavelength ** (-np.arange(h) * 2.0 / x.shape[-1])
    ang = np.asarray(pos, np.float64)[..., None, None] * inv  # [B, T, 1, h]
    x1, x2 = x[..., :h], x[..., h:]
    return np.concatenate([x1 * np.cos(ang) - x2 * np.sin(ang), x2 * np.cos(ang) + x1 * np.sin(ang)], -1)


def test_rope_matches_reference_formula():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2, 5, 3, 16)).astype(np.float32)
    pos = rng.integers(0, 1000, size=(2, 5))
    got = np.asarray(gemma.apply_rope(jnp.asarray(x), jnp.asarray(pos)))
    np.testing.assert_allclose(got, _rope_reference(x, pos), atol=2e-4, rtol=0)


def test_rope_scores_depend_only_on_relative_offset():
    """q·k after RoPE at (m, n) equals that at (m + s, n + s), positions up to ~4k.

    Tolerance: float32 angles up to 4100 rad carry ~4100 * 2^-24 ~ 2.4e-4 rad of rounding, so for unit
    vectors scores agree to about 1e-3.
    """
    rng = np.random.default_rng(1)
    q = rng.normal(size=(64, 1, 1, 32)).astype(np.float32)
    k = rng.normal(size=(64, 1, 1, 32)).astype(np.float32)
    q /= np.linalg.norm(q, axis=-1, keepdims=True)
    k /= np.linalg.norm(k, axis=-1, keepdims=True)
    m = rng.integers(0, 64, size=(64, 1))
    n = rng.integers(0, 64, size=(64, 1))
    scores = []
    for shift in (0, 1, 37, 999, 4000):
        rq = gemma.apply_rope(jnp.asarray(q), jnp.asarray(m + shift))
        rk = gemma.apply_rope(jnp.asarray(k), jnp.asarray(n + shift))
        scores.append(np.asarray(jnp.sum(rq * rk, axis=-1)))
    for s in scores[1:]:
        np.testing.assert_allclose(s, scores[0], atol=1e-3, rtol=0)
    # And the score really depends on the offset (not a constant).
    rq = gemma.apply_rope(jnp.asarray(q), jnp.asarray(m))
    rk = gemma.apply_rope(jnp.asarray(k), jnp.asarray(m + 5))
    assert np.max(np.abs(np.asarray(jnp.sum(rq * rk, -1)) - scores[0])) > 1e-2


def test_adarms_with_zero_modulation_equals_rmsnorm():
    rng = np.random.default_rng(2)
    x = jnp.asarray(rng.normal(size=(2, 7, 16)).astype(np.float32))
    cond = jnp.asarray(rng.normal(size=(2, 16)).astype(np.float32))
    norm = gemma.RMSNorm()
    ada_params = norm.init(jax.random.key(0), x, cond)["params"]
    assert not np.any(ada_params["Dense_0"]["kernel"]) and not np.any(ada_params["Dense_0"]["bias"])
    y_ada, gate = norm.apply({"params": ada_params}, x, cond)
    y_plain, no_gate = norm.apply({"params": {"scale": jnp.zeros(16)}}, x, None)
    assert no_gate is None
    np.testing.assert_array_equal(np.asarray(y_ada), np.asarray(y_plain))
    np.testing.assert_array_equal(np.asarray(gate), 0.0)
    # Independent formula.
    xn = np.asarray(x, np.float64)
    ref = xn / np.sqrt(np.mean(xn**2, -1, keepdims=True) + 1e-6)
    np.testing.assert_allclose(np.asarray(y_plain), ref, atol=1e-5, rtol=1e-5)


def test_adarms_modulation_order_scale_shift_gate():
    rng = np.random.default_rng(3)
    x = jnp.asarray(rng.normal(size=(2, 3, 8)).astype(np.float32))
    cond = jnp.asarray(rng.normal(size=(2, 4)).astype(np.float32))
    kernel = rng.normal(size=(4, 24)).astype(np.float32)
    bias = rng.normal(size=(24,)).astype(np.float32)
    y, gate = gemma.RMSNorm().apply({"params": {"Dense_0": {"kernel": kernel, "bias": bias}}}, x, cond)
    mod = np.asarray(cond, np.float64) @ kernel + bias
    scale, shift, g = mod[:, None, :8], mod[:, None, 8:16], mod[:, None, 16:]
    xn = np.asarray(x, np.float64)
    normed = xn / np.sqrt(np.mean(xn**2, -1, keepdims=True) + 1e-6)
    np.testing.assert_allclose(np.asarray(y), normed * (1 + scale) + shift, atol=1e-5, rtol=1e-5)
    np.testing.assert_allclose(np.asarray(gate), g, atol=1e-5, rtol=1e-5)


@pytest.mark.parametrize(
    "eqn,shape,x_shape",
    [
        ("BTD,NDH->BTNH", (4, 8, 6), (2, 3, 8)),
        ("BSD,CKDH->CBSKH", (2, 1, 8, 6), (2, 3, 8)),
        ("BTNH,NHD->BTD", (4, 6, 8), (2, 3, 4, 6)),
    ],
)
def test_lora_einsum_equals_merged_weight(eqn, shape, x_shape):
    """LoRA output = einsum with openpi's merged weight, computed independently in numpy."""
    cfg = lora_lib.LoRAConfig(rank=3, alpha=6.0)
    mod = lora_lib.Einsum(shape=shape, init_fn=jax.nn.initializers.normal(1.0), lora=cfg)
    x = jnp.asarray(np.random.default_rng(4).normal(size=x_shape).astype(np.float32))
    p = mod.init(jax.random.key(1), eqn, x)["params"]
    assert p["lora_a"].shape == (*shape[:-1], 3) and p["lora_b"].shape == (*shape[:-2], 3, shape[-1])
    y = np.asarray(mod.apply({"params": p}, eqn, x))
    w, a, b = (np.asarray(p[k], np.float64) for k in ("w", "lora_a", "lora_b"))
    if eqn == "BTNH,NHD->BTD":  # openpi's factorisation keeps N in both factors: delta = sum_N a[N] @ b[N']
        ref = np.einsum(eqn, x, w) + cfg.scaling * np.einsum("btnh,nhr,mrd->btd", x, a, b)
    else:
        ref = np.einsum(eqn, x, w + cfg.scaling * np.einsum("...dr,...rh->...dh", a, b))
    np.testing.assert_allclose(y, ref, atol=1e-4, rtol=1e-4)


def test_lora_feed_forward_equals_merged_weights():
    cfg = lora_lib.LoRAConfig(rank=2, alpha=4.0, init_stddev=0.3)
    ff = lora_lib.FeedForward(features=8, hidden_dim=12, lora=cfg)
    x = jnp.asarray(np.random.default_rng(5).normal(size=(2, 3, 8)).astype(np.float32))
    p = ff.init(jax.random.key(2), x)["params"]
    y = np.asarray(ff.apply({"params": p}, x))
    p64 = {k: np.asarray(v, np.float64) for k, v in p.items()}
    g = p64["gating_einsum"] + cfg.scaling * np.einsum("cdr,crf->cdf", p64["gating_einsum_lora_a"], p64["gating_einsum_lora_b"])
    lin = p64["linear"] + cfg.scaling * p64["linear_lora_a"] @ p64["linear_lora_b"]
    xn = np.asarray(x, np.float64)
    gate = xn @ g[0]
    gelu = 0.5 * gate * (1 + np.tanh(np.sqrt(2 / np.pi) * (gate + 0.044715 * gate**3)))
    np.testing.assert_allclose(y, (gelu * (xn @ g[1])) @ lin, atol=1e-4, rtol=1e-4)


def _two_expert_module(**kw):
    cfgs = (gemma.get_config("tiny"), gemma.get_config("tiny_expert"))
    return gemma.Module(configs=cfgs, adarms=(False, True), vocab_size=64, embed_dtype="float32", remat="none", **kw)


def test_expert_inputs_are_validated():
    mod = _two_expert_module()
    x0 = jnp.zeros((1, 2, 32))
    x1 = jnp.zeros((1, 3, 16))
    cond = jnp.zeros((1, 16))
    params = jax.eval_shape(
        lambda: mod.init(
            jax.random.key(0), jnp.zeros((1, 1), jnp.int32), [x0, x1], jnp.zeros((1, 5), jnp.int32),
            jnp.ones((1, 5, 5), bool), [None, cond], method=gemma.Module.init_all,
        )
    )
    pos = jnp.zeros((1, 5), jnp.int32)

    def apply(xs, mask, conds):
        return jax.eval_shape(lambda p: mod.apply(p, xs, pos, mask, conds), params)

    apply([x0, x1], jnp.ones((1, 5, 5), bool), [None, cond])  # the valid call goes through
    with pytest.raises(ValueError, match="expert 1 needs an adaRMS"):
        apply([x0, x1], jnp.ones((1, 5, 5), bool), [None, None])
    with pytest.raises(ValueError, match=r"expert 1 tokens have shape \(1, 3, 32\)"):
        apply([x0, jnp.zeros((1, 3, 32))], jnp.ones((1, 5, 5), bool), [None, cond])
    with pytest.raises(ValueError, match="attention mask has shape"):
        apply([x0, x1], jnp.ones((1, 5, 4), bool), [None, cond])


def test_absent_expert_has_no_weights_and_keeps_indices():
    cfgs = (gemma.get_config("tiny"), None, gemma.get_config("tiny_expert"))
    mod = gemma.Module(configs=cfgs, adarms=(False, False, True), vocab_size=64, embed_dtype="float32", remat="none")
    x0, x2 = jnp.zeros((1, 2, 32)), jnp.zeros((1, 3, 16))
    params = jax.eval_shape(
        lambda: mod.init(
            jax.random.key(0), jnp.zeros((1, 1), jnp.int32), [x0, None, x2], jnp.zeros((1, 5), jnp.int32),
            jnp.ones((1, 5, 5), bool), [None, None, jnp.zeros((1, 16))], method=gemma.Module.init_all,
        )
    )["params"]
    names = set(params["layers"]["attn"]) | set(params["layers"]) | set(params)
    assert "q_einsum_2" in names and "mlp_2" in names and "final_norm_2" in names
    assert not any(n.endswith("_1") for n in names)
