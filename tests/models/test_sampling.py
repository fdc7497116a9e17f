"""KV-cached sampling against a sampler that recomputes the whole sequence every step."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

from priorvla_jax.models import model_configs, pi05
from priorvla_jax.tiny_checkpoint import nondegenerate


@pytest.fixture(scope="module")
def tiny():
    model = pi05.Pi05(model_configs.get_model_config("pi05_tiny"))
    params = nondegenerate(jax.jit(model.init)(jax.random.key(0)), seed=1)
    return model, params


def test_cached_sampling_equals_full_recomputation(tiny, make_observation):
    model, params = tiny
    obs = make_observation(model.config, batch=3, seed=0, masked_camera="right_wrist_0_rgb")
    noise = jax.random.normal(jax.random.key(2), (3, model.config.action_horizon, model.config.action_dim))
    cached = jax.jit(model.sample_actions, static_argnames="num_steps")(params, None, obs, num_steps=5, noise=noise)
    full = jax.jit(model.sample_actions_uncached, static_argnames="num_steps")(params, None, obs, num_steps=5, noise=noise)
    assert np.max(np.abs(np.asarray(full) - np.asarray(noise))) > 0.1  # the sampler moved
    np.testing.assert_allclose(np.asarray(cached), np.asarray(full), atol=1e-5, rtol=0)


def test_bad_observation_is_named(make_observation):
    model = pi05.Pi05(model_configs.get_model_config("pi05_tiny"))
    params = model.param_shapes()
    obs = make_observation(model.config, batch=1, seed=0)
    small = dataclasses.replace(obs, images={**obs.images, "base_0_rgb": np.zeros((1, 28, 28, 3), np.float32)})
    with pytest.raises(ValueError, match=r"image 'base_0_rgb' has shape \(1, 28, 28, 3\); expected \(1, 56, 56, 3\)"):
        jax.eval_shape(lambda p: model.sample_actions(p, None, small, num_steps=2), params)
    missing = dataclasses.replace(obs, images={k: v for k, v in obs.images.items() if k != "left_wrist_0_rgb"})
    with pytest.raises(ValueError, match="no image 'left_wrist_0_rgb'"):
        jax.eval_shape(lambda p: model.sample_actions(p, None, missing, num_steps=2), params)
    short = dataclasses.replace(obs, tokenized_prompt=obs.tokenized_prompt[:, :5])
    with pytest.raises(ValueError, match=r"tokenized_prompt has shape \(1, 5\)"):
        jax.eval_shape(lambda p: model.sample_actions(p, None, short, num_steps=2), params)


def test_unrolled_layers_compute_the_same(tiny, make_observation):
    """The unrolled program (used for FLOP counts) is the same function as the scanned one."""
    model, params = tiny
    unrolled = pi05.Pi05(dataclasses.replace(model.config, unroll_layers=True))
    obs = make_observation(model.config, batch=2, seed=3)
    noise = jax.random.normal(jax.random.key(4), (2, model.config.action_horizon, model.config.action_dim))
    a = jax.jit(model.sample_actions, static_argnames="num_steps")(params, None, obs, num_steps=3, noise=noise)
    b = jax.jit(unrolled.sample_actions, static_argnames="num_steps")(params, None, obs, num_steps=3, noise=noise)
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-5, rtol=0)
