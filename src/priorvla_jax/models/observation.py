"""What the model reads: images per camera, their validity masks and the tokenised prompt."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import dataclasses

import flax.struct
import jax
import numpy as np


@flax.struct.dataclass
class Observation:
    """A batch of model inputs (a pytree).

    images:                {camera: [B, H, W, 3] float32 in [-1, 1]}
    image_masks:           {camera: [B] bool} (False = camera missing: its tokens are neither attended nor
                           counted in positions)
    tokenized_prompt:      [B, L] int32
    tokenized_prompt_mask: [B, L] bool
    state:                 [B, S] float32 or None; pi0.5 reads the state only through the prompt text
    """

    images: dict[str, jax.Array]
    image_masks: dict[str, jax.Array]
    tokenized_prompt: jax.Array
    tokenized_prompt_mask: jax.Array
    state: jax.Array | None = None

    @classmethod
    def from_batch(cls, batch: Mapping, camera_keys: Sequence[str] | None = None) -> Observation:
        """From a data-loader batch (`images`, `image_masks`, `state`, `tokenized_prompt`,
        `tokenized_prompt_mask`; `actions` / `action_is_pad` are ignored). `camera_keys`: keep only these
        cameras (the loader always assembles all three model cameras; a model may read fewer)."""
        obs = cls._from_mapping(batch, image_key="images", mask_key="image_masks")
        if camera_keys is None:
            return obs
        missing = [c for c in camera_keys if c not in obs.images or c not in obs.image_masks]
        if missing:
            raise KeyError(f"batch has no images / image_masks {missing}; cameras given: {sorted(obs.images)}")
        return dataclasses.replace(obs, images={c: obs.images[c] for c in camera_keys},
                                   image_masks={c: obs.image_masks[c] for c in camera_keys})

    @classmethod
    def from_dict(cls, data: Mapping) -> Observation:
        """From `{"image": {...}, "image_mask": {...}, "tokenized_prompt": ..., "tokenized_prompt_mask": ...,
        "state": ...}` (openpi's key names)."""
        return cls._from_mapping(data, image_key="image", mask_key="image_mask")

    @classmethod
    def _from_mapping(cls, data: Mapping, *, image_key: str, mask_key: str) -> Observation:
        for key in (image_key, mask_key, "tokenized_prompt", "tokenized_prompt_mask"):
            if key not in data:
                raise KeyError(f"observation is missing {key!r}; got keys {sorted(data)}")
        return cls(
            images=dict(data[image_key]),
            image_masks=dict(data[mask_key]),
            tokenized_prompt=data["tokenized_prompt"],
            tokenized_prompt_mask=data["tokenized_prompt_mask"],
            state=data.get("state"),
        )


def check_observation(
    obs: Observation, camera_keys: Sequence[str], image_resolution: tuple[int, int], max_token_len: int
) -> int:
    """Validates shapes and dtypes against the model config; returns the batch size. Raises ValueError naming
    the offending key."""
    b = None
    for key in camera_keys:
        if key not in obs.images:
            raise ValueError(f"observation has no image {key!r}; cameras given: {sorted(obs.images)}")
        if key not in obs.image_masks:
            raise ValueError(f"observation has no image_mask {key!r}; masks given: {sorted(obs.image_masks)}")
        img, m = obs.images[key], obs.image_masks[key]
        b = img.shape[0] if b is None else b
        expected = (b, *image_resolution, 3)
        if tuple(img.shape) != expected:
            raise ValueError(f"image {key!r} has shape {tuple(img.shape)}; expected {expected} (B, H, W, 3)")
        if not np.issubdtype(img.dtype, np.floating):
            raise ValueError(f"image {key!r} has dtype {img.dtype}; expected float in [-1, 1]")
        if tuple(m.shape) != (b,) or m.dtype != bool:
            raise ValueError(f"image_mask {key!r} has shape {tuple(m.shape)} dtype {m.dtype}; expected ({b},) bool")
    extra = sorted(set(obs.images) - set(camera_keys))
    if extra:
        raise ValueError(f"observation has images {extra} that the model does not know; cameras: {list(camera_keys)}")
    for name, arr, dtype_ok in (
        ("tokenized_prompt", obs.tokenized_prompt, lambda d: np.issubdtype(d, np.integer)),
        ("tokenized_prompt_mask", obs.tokenized_prompt_mask, lambda d: np.issubdtype(d, np.bool_)),
    ):
        if tuple(arr.shape) != (b, max_token_len) or not dtype_ok(arr.dtype):
            raise ValueError(
                f"{name} has shape {tuple(arr.shape)} dtype {arr.dtype}; expected ({b}, {max_token_len})"
                f" {'int' if name == 'tokenized_prompt' else 'bool'}"
            )
    return b


def example_observation(
    config, batch: int, rng: np.random.Generator | None = None, *, max_prompt_len: int | None = None,
    masked_camera: str | None = None, with_state: bool = False,
) -> Observation:
    """An Observation (numpy) with the shapes `config` (a Pi05Config) expects.

    rng None: zero images and a one-token prompt (enough to compile against). Otherwise images ~ U(-1, 1)
    and prompts of random length in [3, max_prompt_len) (default `max_token_len`) with random ids, drawn in
    the order lengths, images, ids. masked_camera: that camera's mask is False. with_state: zero state
    [B, action_dim] (pi0.5 reads no state tensor, the server passes one).
    """
    h, w = config.image_resolution
    length = config.max_token_len
    if rng is None:
        images = {k: np.zeros((batch, h, w, 3), np.float32) for k in config.camera_keys}
        mask = np.zeros((batch, length), bool)
        mask[:, 0] = True
        tokens = np.zeros((batch, length), np.int32)
    else:
        lengths = rng.integers(3, length if max_prompt_len is None else max_prompt_len, size=batch)
        mask = np.arange(length)[None] < lengths[:, None]
        images = {k: rng.uniform(-1, 1, (batch, h, w, 3)).astype(np.float32) for k in config.camera_keys}
        tokens = np.where(mask, rng.integers(1, config.vocab_size, mask.shape), 0).astype(np.int32)
    return Observation(
        images=images,
        image_masks={k: np.full((batch,), k != masked_camera) for k in config.camera_keys},
        tokenized_prompt=tokens,
        tokenized_prompt_mask=mask,
        state=np.zeros((batch, config.action_dim), np.float32) if with_state else None,
    )
