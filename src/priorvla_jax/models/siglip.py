"""SigLIP vision transformer (big_vision's ViT as openpi uses it: no pooling, a head to the VLM width).

Parameters (plain pytree, openpi's names): `embedding/{kernel [p, p, 3, W], bias}` (patch conv),
`pos_embedding [1, N, W]` (learned, row-major patch grid), `Transformer/encoderblock/...` (scanned, leading
depth axis: `LayerNorm_0`, `MultiHeadDotProductAttention_0/{query,key,value,out}`, `LayerNorm_1`,
`MlpBlock_0/{Dense_0,Dense_1}`), `Transformer/encoder_norm`, `head/{kernel [W, D], bias [D]}`.

dtype behaviour (openpi): the patch embedding and position embedding are float32; the encoder and head
compute in `dtype_mm`. MLPs use tanh-GELU; LayerNorm eps 1e-6.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from priorvla_jax.models import lora


@dataclasses.dataclass(frozen=True)
class Config:
    width: int
    depth: int
    mlp_dim: int
    num_heads: int
    patch_size: int


# big_vision's ViT sizes; the variant string is "<size>/<patch>", e.g. "So400m/14".
_SIZES = {
    "mu": (32, 1, 128, 2),
    "Ti": (192, 12, 768, 3),
    "S": (384, 12, 1536, 6),
    "M": (512, 12, 2048, 8),
    "B": (768, 12, 3072, 12),
    "L": (1024, 24, 4096, 16),
    "So400m": (1152, 27, 4304, 16),
    "H": (1280, 32, 5120, 16),
    "g": (1408, 40, 6144, 16),
    # Ours (not big_vision's): the simulated-ALOHA base pretrained on the CPU.
    "sim": (128, 4, 256, 4),
}


def get_config(variant: str) -> Config:
    size, _, patch = variant.partition("/")
    if size not in _SIZES or not patch.isdigit():
        raise ValueError(f"unknown SigLIP variant {variant!r}; expected '<size>/<patch>' with size in {sorted(_SIZES)}")
    width, depth, mlp_dim, num_heads = _SIZES[size]
    return Config(width=width, depth=depth, mlp_dim=mlp_dim, num_heads=num_heads, patch_size=int(patch))


def _dense_args(cpu_ops: bool) -> dict:
    # `lora.dot_general`: the weight gradient with the input first (lora.einsum says why); otherwise flax's.
    return {"dot_general": lora.dot_general} if cpu_ops else {}


class MlpBlock(nn.Module):
    mlp_dim: int
    dtype_mm: str
    cpu_ops: bool = False

    @nn.compact
    def __call__(self, x):
        inits = dict(kernel_init=nn.initializers.xavier_uniform(), bias_init=nn.initializers.normal(stddev=1e-6),
                     **_dense_args(self.cpu_ops))
        d = x.shape[-1]
        x = nn.Dense(self.mlp_dim, dtype=self.dtype_mm, **inits)(x)
        x = nn.gelu(x, approximate=True)
        return nn.Dense(d, dtype=self.dtype_mm, **inits)(x)


class Encoder1DBlock(nn.Module):
    mlp_dim: int
    num_heads: int
    dtype_mm: str
    cpu_ops: bool = False

    @nn.compact
    def __call__(self, x, _):
        y = nn.LayerNorm(epsilon=1e-6, dtype=self.dtype_mm)(x)
        dense = _dense_args(self.cpu_ops)
        y = nn.MultiHeadDotProductAttention(
            num_heads=self.num_heads, kernel_init=nn.initializers.xavier_uniform(), dtype=self.dtype_mm,
            qkv_dot_general=dense.get("dot_general"), out_dot_general=dense.get("dot_general"),
        )(y, y)
        x = x + y
        y = nn.LayerNorm(epsilon=1e-6, dtype=self.dtype_mm)(x)
        x = x + MlpBlock(self.mlp_dim, self.dtype_mm, self.cpu_ops)(y)
        return x, None


class PatchEmbedding(nn.Module):
    """The patch convolution (kernel = stride = p, no padding) as one matmul over flattened patches.

    images [B, H, W, 3] -> [B, H/p, W/p, width]. Parameters as `nn.Conv`'s (`kernel [p, p, 3, width]`, LeCun
    normal; `bias [width]`, zeros), so checkpoints and fresh inits are unchanged. XLA's CPU backend runs this
    convolution (and its kernel gradient) at a small fraction of its matmul rate (docs/training.md, profile);
    `conv=True` keeps `nn.Conv`, the reference the equivalence tests compare against.
    """

    width: int
    patch_size: int
    conv: bool = False

    @nn.compact
    def __call__(self, image):
        p = self.patch_size
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (p, p, image.shape[-1], self.width), jnp.float32)
        bias = self.param("bias", nn.initializers.zeros_init(), (self.width,), jnp.float32)
        # In float32 whatever the parameters' storage dtype, as `nn.Conv(dtype=jnp.float32)` computed it.
        image, kernel, bias = (jnp.asarray(t, jnp.float32) for t in (image, kernel, bias))
        if self.conv:
            y = jax.lax.conv_general_dilated(
                image, kernel, (p, p), "VALID", dimension_numbers=("NHWC", "HWIO", "NHWC")
            )
            return y + bias
        b, h, w, c = image.shape
        # Axes: h / w the patch grid, p / q the pixel within a patch, c colour, D the width.
        patches = image.reshape(b, h // p, p, w // p, p, c)
        return jnp.einsum("bhpwqc,pqcD->bhwD", patches, kernel) + bias


class Module(nn.Module):
    """images [B, H, W, 3] float in [-1, 1] -> tokens [B, (H/p)*(W/p), num_classes] in dtype_mm."""

    config: Config
    num_classes: int
    dtype_mm: str = "float32"
    remat: Literal["none", "nothing_saveable", "dots_saveable"] = "nothing_saveable"
    unroll_layers: bool = False  # see gemma.Module.unroll_layers
    # The CPU training ops (same math): the patch embedding as a matmul (`PatchEmbedding`), the layers'
    # weight gradients input-first (`lora.dot_general`, a custom VJP).
    cpu_ops: bool = False

    @nn.compact
    def __call__(self, image):
        c = self.config
        p = c.patch_size
        if image.ndim != 4 or image.shape[-1] != 3 or image.shape[1] % p or image.shape[2] % p:
            raise ValueError(f"SigLIP expects images [B, H, W, 3] with H, W multiples of {p}; got {image.shape}")
        image = jnp.asarray(image, jnp.float32)
        x = PatchEmbedding(c.width, p, conv=not self.cpu_ops, name="embedding")(image)
        b, h, w, _ = x.shape
        x = x.reshape(b, h * w, c.width)
        posemb = self.param(
            "pos_embedding", nn.initializers.normal(stddev=1 / np.sqrt(c.width)), (1, h * w, c.width), jnp.float32
        )
        x = (x + posemb).astype(self.dtype_mm)
        x = _Encoder(c, self.dtype_mm, self.remat, self.unroll_layers, self.cpu_ops, name="Transformer")(x)
        # openpi zero-initialises the head, so fresh image tokens are all equal (its bias).
        return nn.Dense(self.num_classes, dtype=self.dtype_mm, kernel_init=nn.initializers.zeros, name="head")(x)


class _Encoder(nn.Module):
    config: Config
    dtype_mm: str
    remat: str
    unroll_layers: bool
    cpu_ops: bool = False

    @nn.compact
    def __call__(self, x):
        c = self.config
        block = Encoder1DBlock
        if self.remat != "none":
            block = nn.remat(block, prevent_cse=False, policy=getattr(jax.checkpoint_policies, self.remat))
        x, _ = nn.scan(
            block,
            variable_axes={"params": 0},
            split_rngs={"params": True},
            in_axes=nn.broadcast,
            length=c.depth,
            unroll=c.depth if self.unroll_layers else 1,
        )(mlp_dim=c.mlp_dim, num_heads=c.num_heads, dtype_mm=self.dtype_mm, cpu_ops=self.cpu_ops,
          name="encoderblock")(x, None)
        return nn.LayerNorm(epsilon=1e-6, name="encoder_norm", dtype=self.dtype_mm)(x)


def upsample_patch_embedding(kernel, factor: int, *, power: int = 1):
    """Patch-embedding kernel [p, p, 3, W] -> [factor p, factor p, 3, W] for images `factor` times larger on
    the same patch grid (so the position embedding is unchanged).

    Each old weight is spread over its factor x factor block and divided by factor**2: the new embedding of
    an image equals the old embedding of that image box-downsampled by `factor` (exactly for box
    downsampling, approximately for a bilinear resize), so training can continue at the higher resolution
    from where it stood. power=2 maps a quantity that scales with the square of the weights (Adam's second
    moment: divided by factor**4).
    """
    k = np.asarray(kernel)
    if k.ndim != 4 or k.shape[0] != k.shape[1] or k.shape[2] != 3:
        raise ValueError(f"patch-embedding kernel must be [p, p, 3, W], got shape {k.shape}")
    if not isinstance(factor, int) or factor < 1:
        raise ValueError(f"factor must be a positive integer, got {factor!r}")
    block = np.ones((factor, factor, 1, 1), k.dtype)
    return np.kron(k, block) / np.asarray(factor, k.dtype) ** (2 * power)
