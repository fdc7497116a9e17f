"""Training-only image augmentation in JAX (openpi's pi0.5 augmentation; docs/data.md), jittable, per example keyed.

Non-wrist cameras: a random 95% crop resized back to full size and a rotation in [-5, 5] degrees, done as
one affine resampling (bilinear, zeros outside). All cameras: colour jitter with brightness 0.3, contrast
0.4, saturation 0.5 (factors uniform in [1 - a, 1 + a]), applied in [0, 1] and clipped.
Images are [B, H, W, 3] float32 in [-1, 1], in and out.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp

CROP_SCALE = 0.95
MAX_ROTATION_DEG = 5.0
BRIGHTNESS, CONTRAST, SATURATION = 0.3, 0.4, 0.5
WRIST_CAMERAS = ("left_wrist_0_rgb", "right_wrist_0_rgb")


def augmentation_key(seed: int, step: int) -> jax.Array:
    """The key of a step's augmentation: pure in (seed, step), like the batch itself."""
    return jax.random.fold_in(jax.random.key(seed), step)


def _crop_rotate(key: jax.Array, image: jax.Array) -> jax.Array:
    """image [H, W, 3]: random 95% crop (resized back) + rotation, as one inverse affine map."""
    h, w = image.shape[:2]
    k_off, k_rot = jax.random.split(key)
    # Crop window of (0.95 H, 0.95 W) at a random offset; output pixel p maps to window coordinates.
    max_off = jnp.array([h, w], jnp.float32) * (1.0 - CROP_SCALE)
    offset = jax.random.uniform(k_off, (2,)) * max_off
    angle = jnp.deg2rad(jax.random.uniform(k_rot, (), minval=-MAX_ROTATION_DEG, maxval=MAX_ROTATION_DEG))
    ys, xs = jnp.meshgrid(jnp.arange(h, dtype=jnp.float32), jnp.arange(w, dtype=jnp.float32), indexing="ij")
    cy, cx = (h - 1) / 2.0, (w - 1) / 2.0
    # Rotate output coordinates about the centre, then scale into the crop window.
    dy, dx = ys - cy, xs - cx
    ry = jnp.cos(angle) * dy - jnp.sin(angle) * dx
    rx = jnp.sin(angle) * dy + jnp.cos(angle) * dx
    src_y = (ry + cy) * CROP_SCALE + offset[0]
    src_x = (rx + cx) * CROP_SCALE + offset[1]
    channels = [
        jax.scipy.ndimage.map_coordinates(image[..., c], [src_y, src_x], order=1, mode="constant", cval=0.0)
        for c in range(image.shape[-1])
    ]
    return jnp.stack(channels, axis=-1)


def _color_jitter(key: jax.Array, image01: jax.Array) -> jax.Array:
    kb, kc, ks = jax.random.split(key, 3)
    b = jax.random.uniform(kb, (), minval=1 - BRIGHTNESS, maxval=1 + BRIGHTNESS)
    c = jax.random.uniform(kc, (), minval=1 - CONTRAST, maxval=1 + CONTRAST)
    s = jax.random.uniform(ks, (), minval=1 - SATURATION, maxval=1 + SATURATION)
    x = jnp.clip(image01 * b, 0.0, 1.0)
    gray = x @ jnp.array([0.299, 0.587, 0.114], jnp.float32)
    x = jnp.clip((x - gray.mean()) * c + gray.mean(), 0.0, 1.0)
    gray = (x @ jnp.array([0.299, 0.587, 0.114], jnp.float32))[..., None]
    return jnp.clip((x - gray) * s + gray, 0.0, 1.0)


def _augment_one(key: jax.Array, image: jax.Array, geometric: bool) -> jax.Array:
    k_geo, k_col = jax.random.split(key)
    x01 = (image + 1.0) / 2.0
    if geometric:
        x01 = _crop_rotate(k_geo, x01)
    return _color_jitter(k_col, x01) * 2.0 - 1.0


@functools.partial(jax.jit, static_argnames="geometric")
def augment_images(key: jax.Array, images: dict[str, jax.Array], example_ids: jax.Array,
                   geometric: bool = True) -> dict[str, jax.Array]:
    """images: {cam: [B, H, W, 3]}; example_ids [B]: global example numbers (so a host's slice gets the
    same augmentation as it would in a single-host run). geometric=False skips the crop and rotation (colour
    jitter only, with the same keys)."""
    out = {}
    for i, (cam, batch) in enumerate(sorted(images.items())):
        cam_key = jax.random.fold_in(key, i)
        keys = jax.vmap(lambda n: jax.random.fold_in(cam_key, n))(example_ids)
        fn = lambda k, im: _augment_one(k, im, geometric and cam not in WRIST_CAMERAS)  # noqa: E731
        out[cam] = jax.vmap(fn)(keys, batch)
    return out
