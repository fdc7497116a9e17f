"""Continuing at a higher resolution: the upsampled patch embedding reproduces the old model's tokens."""

import jax
import numpy as np
import pytest

from priorvla_jax.models import siglip


def _module(patch: int) -> siglip.Module:
    return siglip.Module(siglip.get_config(f"sim/{patch}"), num_classes=16, remat="none")


def test_upsampled_patch_embedding_equals_old_model_on_box_downsampled_image():
    rng = np.random.default_rng(0)
    big = rng.uniform(-1, 1, size=(2, 112, 112, 3)).astype(np.float32)
    small = big.reshape(2, 56, 2, 56, 2, 3).mean(axis=(2, 4))  # 2x2 box downsampling, computed independently
    old = _module(14).init(jax.random.key(0), small)["params"]
    # Non-zero head so the tokens depend on the image (openpi's init zeroes it).
    old["head"]["kernel"] = rng.normal(size=old["head"]["kernel"].shape).astype(np.float32)
    new = jax.tree.map(lambda x: x, old)
    new["embedding"] = dict(old["embedding"], kernel=siglip.upsample_patch_embedding(old["embedding"]["kernel"], 2))
    assert new["embedding"]["kernel"].shape == (28, 28, 3, 128)
    want = _module(14).apply({"params": old}, small)
    got = _module(28).apply({"params": new}, big)
    np.testing.assert_allclose(np.asarray(got), np.asarray(want), rtol=1e-4, atol=1e-4)
    # And it is the image that matters: another image gives other tokens.
    other = _module(28).apply({"params": new}, big[::-1])
    assert np.abs(np.asarray(other) - np.asarray(want)).max() > 1e-2


def test_upsample_second_moment_scales_with_the_fourth_power():
    k = np.arange(2 * 2 * 3 * 4, dtype=np.float32).reshape(2, 2, 3, 4) + 1
    up = siglip.upsample_patch_embedding(k, 3, power=2)
    assert up.shape == (6, 6, 3, 4)
    np.testing.assert_allclose(up[4, 2], k[1, 0] / 81)
    np.testing.assert_allclose(siglip.upsample_patch_embedding(k, 3)[5, 5], k[1, 1] / 9)
    with pytest.raises(ValueError, match=r"\[p, p, 3, W\]"):
        siglip.upsample_patch_embedding(k[..., 0], 2)
