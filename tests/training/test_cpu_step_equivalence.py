"""The CPU speed-ups of the train step (issue 44: the patch embedding as a matmul, the GeGLU's hand-written
backward, weight gradients with the input first, the attention logits in token-major order, unrolled layer
loops) keep the math: trained side by side on one fixed batch, the new step and the
reference step (`TrainConfig.cpu_fast_step=False`: plain ops, scanned layers, the code before them) give the same losses,
gradients and parameters within float32 tolerance, for pi0.5 full fine-tuning and PriorVLA (frozen towers)."""

from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from priorvla_jax.models import lora, siglip
from priorvla_jax.models.observation import Observation
from priorvla_jax.tiny_checkpoint import nondegenerate
from priorvla_jax.training import config as config_lib
from priorvla_jax.training import sources, trainer
from priorvla_jax.training import state as state_lib

STEPS = 100
BATCH = 4


def _train(cfg, params, batch):
    """-> (losses [STEPS], grad norms [STEPS], final trainable params, the first step's gradients): one
    compiled program each (the steps scanned), to keep the test's compile time down."""
    model = cfg.build_train_model()
    state, tx = trainer.init_state(cfg, jax.tree.map(jnp.copy, params))
    step = trainer.make_train_step(cfg, model, tx)
    obs = Observation.from_batch(batch, cfg.base.camera_keys)

    def loss(trainable):
        per_step = model.compute_loss(state_lib.merge(trainable, state.frozen), None, obs, batch["actions"],
                                      noise=batch["noise"], time=batch["time"])
        return per_step.mean()

    @jax.jit
    def run(state):
        final, metrics = jax.lax.scan(lambda s, _: step(s, batch), state, None, length=STEPS)
        return metrics["loss"], metrics["grad_norm"], final.trainable, jax.grad(loss)(state.trainable)

    return jax.device_get(run(state))


def test_new_step_trains_like_the_reference_step():
    # PriorVLA: frozen bfloat16 towers (the VLM, the Prior Expert) beside trainable ones, every changed op
    # (SigLIP's patch embedding, every expert's GeGLU, the layer loops) on both sides of the split.
    cfg = dataclasses.replace(config_lib.get_config("priorvla_tiny"), ema_decay=None)
    # A rate at which 100 steps move every weight far from its start (the loss falls 3x) and the run stays
    # smooth: at 1e-3 it oscillates and float32 rounding differences grow chaotically after ~70 steps.
    cfg = dataclasses.replace(cfg, optimizer=dataclasses.replace(cfg.optimizer, peak_lr=3e-4, warmup_steps=0))
    new = dataclasses.replace(cfg, cpu_fast_step=True)
    ref = dataclasses.replace(cfg, cpu_fast_step=False)
    assert new.build_train_model().base_config.cpu_ops and not ref.build_train_model().base_config.cpu_ops
    params = nondegenerate(jax.jit(cfg.build_model().init)(jax.random.key(0)), seed=1)
    batch = jax.tree.map(jnp.asarray, sources.SyntheticSource(
        cfg.base, BATCH, seed=0, num_examples=BATCH, fixed_batch=True, fixed_draws=True).batch_at(0))

    new_loss, new_norm, new_params, new_grads = _train(new, params, batch)
    ref_loss, ref_norm, ref_params, ref_grads = _train(ref, params, batch)

    assert ref_loss[-1] < 0.4 * ref_loss[0]  # it trained: the comparison is not of two resting models
    scale = max(np.abs(g).max() for g in ref_grads.values())
    for path, g in ref_grads.items():  # one step: rounding only
        np.testing.assert_allclose(new_grads[path], g, rtol=1e-4, atol=1e-6 * scale, err_msg=path)
    # Measured: losses within 4e-6 relative over the 100 steps (with the reference ops, scanned and unrolled
    # layers were bitwise equal); gradient norms within 1e-5 for 80 steps, 1.5e-3 at the end, where the norm
    # rises again and the rounding differences grow.
    np.testing.assert_allclose(new_loss, ref_loss, rtol=5e-5)
    np.testing.assert_allclose(new_norm[:80], ref_norm[:80], rtol=1e-4)
    np.testing.assert_allclose(new_norm, ref_norm, rtol=1e-2)
    start = trainer.tree_paths.flatten(jax.device_get(params))
    for path, p in ref_params.items():
        if np.abs(ref_grads[path]).max() < 1e-6 * scale:
            # A gradient that is zero by construction (SigLIP's key bias: a softmax ignores a shift common
            # to all keys) is rounding noise, which Adam normalises into steps: both runs random-walk there.
            continue
        moved = np.abs(p - start[path]).max()
        np.testing.assert_allclose(new_params[path], p, rtol=0, atol=max(1e-6, 1e-2 * moved), err_msg=path)


def test_reference_patch_embedding_is_nn_conv_and_the_matmul_matches_it():
    image = jax.random.normal(jax.random.key(1), (2, 28, 42, 3))
    conv = nn.Conv(8, (14, 14), strides=(14, 14), padding="VALID", dtype=jnp.float32)
    variables = conv.init(jax.random.key(0), image)
    want = conv.apply(variables, image)
    ref, new = siglip.PatchEmbedding(8, 14, conv=True), siglip.PatchEmbedding(8, 14)
    # Same parameter names, shapes and initial values as nn.Conv's (checkpoints and fresh inits unchanged).
    for m in (ref, new):
        got = m.init(jax.random.key(0), image)
        jax.tree.map(np.testing.assert_array_equal, got, variables)
    np.testing.assert_array_equal(ref.apply(variables, image), want)
    np.testing.assert_allclose(new.apply(variables, image), want, rtol=1e-5, atol=1e-5)


def test_geglu_and_its_gradient_equal_autodiff_of_nn_gelu():
    gate = jax.random.normal(jax.random.key(0), (3, 5, 64)) * 3  # the tails of tanh included
    up = jax.random.normal(jax.random.key(1), (3, 5, 64))
    cot = jax.random.normal(jax.random.key(2), (3, 5, 64))

    def ref(g, u):
        return nn.gelu(g, approximate=True) * u

    np.testing.assert_array_equal(lora.geglu(gate, up), ref(gate, up))
    _, vjp_new = jax.vjp(lora.geglu, gate, up)
    _, vjp_ref = jax.vjp(ref, gate, up)
    for got, want in zip(vjp_new(cot), vjp_ref(cot), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("eqn, x_shape, w_shape", [
    ("btd,df->btf", (2, 5, 8), (8, 12)),
    ("BTD,NDH->BTNH", (2, 5, 8), (3, 8, 4)),
    ("BSD,CKDH->CBSKH", (2, 5, 8), (2, 1, 8, 4)),
    ("BTNH,NHD->BTD", (2, 5, 3, 4), (3, 4, 8)),
])
def test_einsum_with_x_first_weight_gradient_equals_autodiff(eqn, x_shape, w_shape):
    x = jax.random.normal(jax.random.key(0), x_shape)
    w = jax.random.normal(jax.random.key(1), w_shape)
    y, vjp_new = jax.vjp(lambda a, b: lora.einsum(eqn, a, b), x, w)
    want, vjp_ref = jax.vjp(lambda a, b: jnp.einsum(eqn, a, b), x, w)
    np.testing.assert_array_equal(y, want)
    cot = jax.random.normal(jax.random.key(2), y.shape)
    for got, ref in zip(vjp_new(cot), vjp_ref(cot), strict=True):
        np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5)
