"""The train step's arithmetic against a few lines of numpy written independently: the masked mean,
gradient accumulation (exact: sum and count), global-norm clipping with AdamW and weight decay on every
trainable leaf (times its group's multiplier), and the EMA."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from priorvla_jax.models import model as model_lib
from priorvla_jax.models.observation import Observation
from priorvla_jax.tiny_checkpoint import nondegenerate
from priorvla_jax.training import config as config_lib
from priorvla_jax.training import optimizer as optimizer_lib
from priorvla_jax.training import sources, trainer
from priorvla_jax.training import state as state_lib


@pytest.fixture(scope="module")
def tiny():
    cfg = dataclasses.replace(config_lib.get_config("priorvla_tiny"), ema_decay=None)
    model = cfg.build_model()
    params = nondegenerate(jax.jit(model.init)(jax.random.key(0)), seed=1)
    return cfg, model, params


def test_masked_mean_loss_is_sum_over_valid_steps_over_their_count():
    rng = np.random.default_rng(0)
    per_step = rng.uniform(0, 2, (5, 7)).astype(np.float32)
    pad = rng.uniform(size=(5, 7)) < 0.6
    pad[2] = True  # an example with no valid step
    want = (per_step * ~pad).sum() / (~pad).sum()
    assert float(model_lib.masked_mean_loss(jnp.asarray(per_step), jnp.asarray(pad))) == pytest.approx(want, rel=1e-6)
    assert float(model_lib.masked_mean_loss(jnp.asarray(per_step))) == pytest.approx(per_step.mean(), rel=1e-6)
    assert float(model_lib.masked_mean_loss(jnp.asarray(per_step), jnp.ones((5, 7), bool))) == 0.0  # nothing valid


def _padded_batch(cfg):
    """A fixed batch of 8 whose first half is mostly padding and second half is not: per-micro-batch
    means weight the halves very differently from the global masked mean."""
    batch = sources.SyntheticSource(cfg.base, 8, seed=0, num_examples=8, fixed_batch=True, fixed_draws=True).batch_at(0)
    h = cfg.base.action_horizon
    pad = np.zeros((8, h), bool)
    pad[:4, 1:] = True  # one valid step each
    pad[5, h // 2:] = True
    batch["action_is_pad"] = pad
    return batch


# An "optimiser" whose state is the last gradient it was given (and whose update is zero).
KEEP_GRADIENT = optax.GradientTransformation(
    init=lambda p: jax.tree.map(jnp.zeros_like, p),
    update=lambda g, state, params=None: (jax.tree.map(jnp.zeros_like, g), g),
)


def _gradient_step(cfg, model, params, batch, accum):
    """One step: (loss metric, the gradient the optimiser received)."""
    cfg = dataclasses.replace(cfg, grad_accum_steps=accum, mask_padded_actions=True)
    state, _ = trainer.init_state(cfg, params)
    state = dataclasses.replace(state, opt_state=KEEP_GRADIENT.init(state.trainable))
    new, metrics = jax.jit(trainer.make_train_step(cfg, model, KEEP_GRADIENT))(state, batch)
    return float(metrics["loss"]), {p: np.asarray(g) for p, g in new.opt_state.items()}


def test_gradient_accumulation_is_the_global_masked_mean(tiny):
    cfg, model, params = tiny
    batch = _padded_batch(cfg)
    # The loss written out: per-step squared error of the model's velocity, masked mean over the batch.
    merged = state_lib.merge(*state_lib.split(cfg.model, params)[:2])
    per_step = np.asarray(model.compute_loss(merged, None, Observation.from_batch(batch), batch["actions"],
                                             noise=batch["noise"], time=batch["time"]))
    valid = ~batch["action_is_pad"]
    want = (per_step * valid).sum() / valid.sum()
    loss1, grads1 = _gradient_step(cfg, model, params, batch, accum=1)
    assert loss1 == pytest.approx(want, rel=1e-5)
    # Some gradients are zero up to rounding (e.g. SigLIP's key bias: softmax ignores a shift), so the
    # absolute tolerance is relative to the largest gradient of all.
    atol = 1e-6 * max(float(np.abs(g).max()) for g in grads1.values())
    for accum in (2, 4):
        loss, grads = _gradient_step(cfg, model, params, batch, accum=accum)
        assert loss == pytest.approx(want, rel=1e-5), accum
        for p in grads1:
            np.testing.assert_allclose(grads[p], grads1[p], rtol=1e-4, atol=atol, err_msg=f"accum {accum}: {p}")


def test_clip_adamw_weight_decay_and_multipliers_match_numpy(tiny):
    """Two steps: the first gradient (global norm 50) is clipped to norm 1, the second (norm 0.5) is not,
    which changes Adam's moments; weight decay applies to every trainable leaf, scaled with the update."""
    cfg, _, params = tiny
    opt = dataclasses.replace(cfg.optimizer, weight_decay=0.3, peak_lr=1e-2, warmup_steps=4, decay_steps=100)
    trainable, _, groups = state_lib.split(cfg.model, params)
    rng = np.random.default_rng(3)
    raw = [{p: rng.standard_normal(x.shape).astype(np.float32) for p, x in trainable.items()} for _ in range(2)]
    norm = lambda g: np.sqrt(sum(float(np.sum(x.astype(np.float64) ** 2)) for x in g.values()))  # noqa: E731
    grads = [{p: x * (n / norm(g)) for p, x in g.items()} for g, n in zip(raw, (50.0, 0.5))]

    tx = optimizer_lib.make_optimizer(opt, groups)
    p_jax, state = dict(trainable), tx.init(trainable)
    for g in grads:
        updates, state = jax.jit(tx.update)(g, state, p_jax)
        p_jax = optax.apply_updates(p_jax, updates)

    mult = dict(opt.lr_multipliers)
    init_lr = opt.peak_lr / (opt.warmup_steps + 1)
    lrs = [init_lr + (opt.peak_lr - init_lr) * t / opt.warmup_steps for t in (0, 1)]  # linear warm-up
    p_np = {p: np.asarray(x, np.float64) for p, x in trainable.items()}
    m = {p: 0.0 for p in p_np}
    v = {p: 0.0 for p in p_np}
    for t, g in enumerate(grads, start=1):
        scale = min(1.0, opt.clip_gradient_norm / norm(g))
        for p in p_np:
            gc = g[p].astype(np.float64) * scale
            m[p] = opt.b1 * m[p] + (1 - opt.b1) * gc
            v[p] = opt.b2 * v[p] + (1 - opt.b2) * gc**2
            adam = (m[p] / (1 - opt.b1**t)) / (np.sqrt(v[p] / (1 - opt.b2**t)) + opt.eps)
            p_np[p] = p_np[p] - mult[groups[p]] * lrs[t - 1] * (adam + opt.weight_decay * p_np[p])
    for p in p_np:
        np.testing.assert_allclose(np.asarray(p_jax[p]), p_np[p], rtol=2e-5, atol=1e-7, err_msg=p)
    # Without the clip the result differs (the check above is sensitive to it).
    tx_noclip = optimizer_lib.make_optimizer(dataclasses.replace(opt, clip_gradient_norm=1e9), groups)
    q, s = dict(trainable), tx_noclip.init(trainable)
    for g in grads:
        u, s = jax.jit(tx_noclip.update)(g, s, q)
        q = optax.apply_updates(q, u)
    assert max(float(np.max(np.abs(np.asarray(q[p]) - p_np[p]))) for p in p_np) > 1e-4


def test_ema_is_the_exponential_average_of_the_trained_weights(tiny):
    cfg, model, params = tiny
    cfg = dataclasses.replace(cfg, ema_decay=0.9)
    tx = optax.sgd(0.5)
    state, _ = trainer.init_state(cfg, params)
    state = dataclasses.replace(state, opt_state=tx.init(state.trainable))
    step = jax.jit(trainer.make_train_step(cfg, model, tx))
    src = sources.SyntheticSource(cfg.base, 8, seed=0, num_examples=16)
    ema = {p: np.asarray(x, np.float64) for p, x in state.trainable.items()}
    for k in range(3):
        state, _ = step(state, src.batch_at(k))
        ema = {p: 0.9 * ema[p] + 0.1 * np.asarray(state.trainable[p], np.float64) for p in ema}
    for p in ema:
        np.testing.assert_allclose(np.asarray(state.ema[p]), ema[p], rtol=1e-5, atol=1e-7, err_msg=p)
    assert any(np.max(np.abs(np.asarray(state.ema[p]) - np.asarray(state.trainable[p]))) > 1e-4 for p in ema)
