"""Image conversions shared by the policies and the transforms (numpy, CPU side).

Conventions: a policy-level image is HWC uint8 RGB. Model images are float32 in [-1, 1].
"""

from __future__ import annotations

import numpy as np
from PIL import Image

from priorvla_jax.data.errors import DataDtypeError, DataShapeError, as_array


def to_hwc_uint8(image, *, key: str, layout: str = "auto") -> np.ndarray:
    """Converts one camera image to HWC uint8.

    Accepts HWC or CHW (3 channels), uint8, or float in [0, 1] (scaled by 255 and truncated as openpi does).
    `layout` is "auto" (CHW when the first axis is 3 and the last is not), "hwc" or "chw".

    Returns: [H, W, 3] uint8.
    """
    image = as_array(image, key=key, where="image")
    if image.ndim != 3:
        raise DataShapeError(f"image {key!r}: expected 3 dims (HWC or CHW with 3 channels), got shape {image.shape}")
    if layout == "auto":
        layout = "chw" if image.shape[0] == 3 and image.shape[-1] != 3 else "hwc"
    if layout == "chw":
        if image.shape[0] != 3:
            raise DataShapeError(f"image {key!r}: expected CHW with 3 channels, got shape {image.shape}")
        image = np.transpose(image, (1, 2, 0))
    elif layout == "hwc":
        if image.shape[-1] != 3:
            raise DataShapeError(f"image {key!r}: expected HWC with 3 channels, got shape {image.shape}")
    else:
        raise ValueError(f"layout must be 'auto', 'hwc' or 'chw', got {layout!r}")
    if image.dtype == np.uint8:
        return np.ascontiguousarray(image)
    if np.issubdtype(image.dtype, np.floating):
        # openpi truncates (255 * img).astype(uint8); we round, so that k / 255 in float32 comes back as k.
        return np.ascontiguousarray(np.round(255.0 * np.clip(image, 0.0, 1.0)).astype(np.uint8))
    raise DataDtypeError(f"image {key!r}: expected uint8 or float in [0, 1], got dtype {image.dtype}")


def resize_with_pad(image: np.ndarray, height: int, width: int) -> np.ndarray:
    """Resizes [..., H, W, 3] uint8 images to [..., height, width, 3] keeping the aspect ratio, zero-padding.

    Matches openpi's `image_tools.resize_with_pad` for uint8 input: PIL bilinear resize to the largest size
    that fits, then black padding centred (extra pixel on the bottom/right).
    """
    if image.shape[-3:-1] == (height, width):
        return image
    leading = image.shape[:-3]
    flat = image.reshape((-1, *image.shape[-3:]))
    out = np.stack([_resize_one(frame, height, width) for frame in flat])
    return out.reshape((*leading, height, width, image.shape[-1]))


def _resize_one(frame: np.ndarray, height: int, width: int) -> np.ndarray:
    cur_h, cur_w = frame.shape[:2]
    ratio = max(cur_w / width, cur_h / height)
    new_h, new_w = int(cur_h / ratio), int(cur_w / ratio)
    resized = np.asarray(Image.fromarray(frame).resize((new_w, new_h), resample=Image.BILINEAR))
    out = np.zeros((height, width, frame.shape[-1]), dtype=frame.dtype)
    top = (height - new_h) // 2
    left = (width - new_w) // 2
    out[top : top + new_h, left : left + new_w] = resized
    return out


def uint8_to_unit_range(image: np.ndarray) -> np.ndarray:
    """uint8 [0, 255] -> float32 [-1, 1] (openpi's convention: x / 255 * 2 - 1)."""
    return image.astype(np.float32) / 255.0 * 2.0 - 1.0
