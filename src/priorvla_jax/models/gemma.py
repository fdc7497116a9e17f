"""A Gemma transformer whose tokens are routed to several experts that share one attention.

Expert `i` owns its own weights (parameter names carry the suffix `""` for expert 0 and `_i` otherwise, as
openpi names them); all tokens of all experts attend jointly through one attention over the concatenated
sequence `[tokens of expert 0, tokens of expert 1, ...]`. An expert may be absent from the model (`None` in
`configs`: no weights, index kept) or absent from one call (`None` in the inputs: not run at all).

Conventions (openpi's pi0.5, checked against its fixtures):
- RMSNorm `x * rsqrt(mean(x^2) + 1e-6) * (1 + scale)` in float32; adaRMSNorm replaces `(1 + scale)` by a
  modulation `Dense(cond) -> (scale, shift, gate)` and the residual becomes `x + gate * sublayer(norm(x))`.
- Multi-query / grouped attention, RoPE (split halves, max wavelength 10_000) on q and k, q scaled by
  `head_dim ** -0.5`, logits in float32, masked logits = a finite large negative, softmax in float32.
- Layers are scanned (`nn.scan`, leading depth axis on every layer parameter) and optionally rematerialised.
- The KV cache holds post-RoPE keys and values `[L, B, S, K, H]` of the tokens already processed.
- Each layer sows its output hidden states (per expert) and its attention probabilities `[B, K, G, T, S]`
  into the `intermediates` collection (stacked over layers; only when the caller makes it mutable), so
  tests can check hidden states and the mask at every layer.

Einsum axes (openpi's letters): B batch, T query tokens, S key/value tokens (the cache and T), D model
width, N query heads, K key/value heads, G query heads per key/value head (N = K * G), H head width, C the
stacked (k, v) pair of `kv_einsum`; in `qkv_einsum` (N = K), S is instead the stacked (q, k, v) triple.
"""

from __future__ import annotations

from collections.abc import Sequence
import dataclasses
from typing import Literal

import flax.linen as nn
import jax
import jax.numpy as jnp

from priorvla_jax.models import lora as lora_lib

# openpi's masked-logit value: finite, so a row with no valid key attends uniformly (garbage, never used).
MASKED_LOGIT = -2.3819763e38
PALIGEMMA_VOCAB_SIZE = 257_152

KVCache = tuple[jax.Array, jax.Array]  # keys, values: [L, B, S, K, H] each


@dataclasses.dataclass(frozen=True)
class Config:
    width: int
    depth: int
    mlp_dim: int
    num_heads: int
    num_kv_heads: int
    head_dim: int
    lora_configs: tuple[tuple[str, lora_lib.LoRAConfig], ...] = ()  # keys "attn", "ffn"

    def lora(self, name: str) -> lora_lib.LoRAConfig | None:
        return dict(self.lora_configs).get(name)


def _lora_pair(rank: int) -> tuple[tuple[str, lora_lib.LoRAConfig], ...]:
    # openpi: alpha = rank on attention and feed-forward.
    cfg = lora_lib.LoRAConfig(rank=rank, alpha=float(rank))
    return (("attn", cfg), ("ffn", cfg))


_VARIANTS: dict[str, Config] = {
    # openpi's variants.
    "dummy": Config(width=64, depth=4, mlp_dim=128, num_heads=8, num_kv_heads=1, head_dim=16),
    "gemma_300m": Config(width=1024, depth=18, mlp_dim=4096, num_heads=8, num_kv_heads=1, head_dim=256),
    "gemma_2b": Config(width=2048, depth=18, mlp_dim=16_384, num_heads=8, num_kv_heads=1, head_dim=256),
    "gemma_2b_lora": Config(
        width=2048, depth=18, mlp_dim=16_384, num_heads=8, num_kv_heads=1, head_dim=256, lora_configs=_lora_pair(16)
    ),
    "gemma_300m_lora": Config(
        width=1024, depth=18, mlp_dim=4096, num_heads=8, num_kv_heads=1, head_dim=256, lora_configs=_lora_pair(32)
    ),
    "dummy_lora": Config(
        width=64, depth=4, mlp_dim=128, num_heads=8, num_kv_heads=1, head_dim=16, lora_configs=_lora_pair(4)
    ),
    # Ours, for CPU work: 2 layers, narrow; the VLM / expert pair share heads and head_dim as required.
    "tiny": Config(width=32, depth=2, mlp_dim=64, num_heads=4, num_kv_heads=1, head_dim=8),
    "tiny_expert": Config(width=16, depth=2, mlp_dim=32, num_heads=4, num_kv_heads=1, head_dim=8),
    # Ours, for the simulated-ALOHA base pretrained on the CPU (~1.4M parameters with SigLIP "sim").
    "sim": Config(width=128, depth=4, mlp_dim=256, num_heads=4, num_kv_heads=1, head_dim=32),
    "sim_expert": Config(width=64, depth=4, mlp_dim=128, num_heads=4, num_kv_heads=1, head_dim=32),
    "sim_lora": Config(width=128, depth=4, mlp_dim=256, num_heads=4, num_kv_heads=1, head_dim=32, lora_configs=_lora_pair(8)),
    "sim_expert_lora": Config(
        width=64, depth=4, mlp_dim=128, num_heads=4, num_kv_heads=1, head_dim=32, lora_configs=_lora_pair(8)
    ),
    "tiny_lora": Config(
        width=32, depth=2, mlp_dim=64, num_heads=4, num_kv_heads=1, head_dim=8, lora_configs=_lora_pair(4)
    ),
    "tiny_expert_lora": Config(
        width=16, depth=2, mlp_dim=32, num_heads=4, num_kv_heads=1, head_dim=8, lora_configs=_lora_pair(4)
    ),
}


def get_config(variant: str) -> Config:
    try:
        return _VARIANTS[variant]
    except KeyError:
        raise ValueError(f"unknown gemma variant {variant!r}; known: {sorted(_VARIANTS)}") from None


def expert_suffix(i: int) -> str:
    """Parameter-name suffix of expert i: '' for expert 0, '_i' otherwise (openpi's convention)."""
    return "" if i == 0 else f"_{i}"


def apply_rope(x, positions, max_wavelength: float = 10_000.0):
    """Rotary embedding, split-halves convention. x: [B, T, N, H], positions: [B, T] -> [B, T, N, H]."""
    half = x.shape[-1] // 2
    freq_exponents = (2.0 / x.shape[-1]) * jnp.arange(half, dtype=jnp.float32)
    timescale = max_wavelength**freq_exponents
    radians = positions[..., None].astype(jnp.float32) / timescale  # [B, T, H/2]
    radians = radians[..., None, :]  # [B, T, 1, H/2]
    sin, cos = jnp.sin(radians), jnp.cos(radians)
    x1, x2 = jnp.split(x, 2, axis=-1)
    return jnp.concatenate([x1 * cos - x2 * sin, x2 * cos + x1 * sin], axis=-1).astype(x.dtype)


class RMSNorm(nn.Module):
    """Gemma RMSNorm, or adaRMSNorm when `cond` is given.

    x: [B, T, D], cond: [B, C] or None -> (normed [B, T, D] in x.dtype, gate [B, 1, D] or None).
    Parameters: `scale [D]` (plain) or `Dense_0/{kernel [C, 3D], bias [3D]}` (adaptive).
    """

    @nn.compact
    def __call__(self, x, cond):
        dtype = x.dtype
        var = jnp.mean(jnp.square(x.astype(jnp.float32)), axis=-1, keepdims=True)
        normed = x * jax.lax.rsqrt(var + 1e-6)  # float32 by promotion
        if cond is None:
            scale = self.param("scale", nn.initializers.zeros_init(), (x.shape[-1],))
            return (normed * (1 + scale)).astype(dtype), None
        # openpi zero-initialises the modulation, so a fresh adaRMS layer is an identity with zero gate.
        modulation = nn.Dense(3 * x.shape[-1], kernel_init=nn.initializers.zeros, dtype=dtype)(cond)
        scale, shift, gate = jnp.split(modulation[:, None, :], 3, axis=-1)
        return (normed * (1 + scale) + shift).astype(dtype), gate


def _gated_residual(x, y, gate):
    if x is None:
        return None
    return x + y if gate is None else x + y * gate


class Attention(nn.Module):
    """Joint attention over all present experts' tokens, each projected with its own expert's weights."""

    configs: Sequence[Config | None]
    cpu_ops: bool = False  # see Module.cpu_ops

    @nn.compact
    def __call__(self, xs, positions, attn_mask, kv_cache: KVCache | None):
        """xs: per expert [B, T_i, D_i] or None; positions: [B, T]; attn_mask: [B, T, S] bool with
        S = (cached length) + T; kv_cache: ([B, S_c, K, H], [B, S_c, K, H]) or None.

        Returns (per-expert outputs [B, T_i, D_i] or None, new cache ([B, S, K, H], [B, S, K, H])).
        """
        present = [(i, x, c) for i, (x, c) in enumerate(zip(xs, self.configs, strict=True)) if x is not None]
        head = present[0][2]
        for _, _, c in present:
            if (c.num_heads, c.num_kv_heads, c.head_dim) != (head.num_heads, head.num_kv_heads, head.head_dim):
                raise ValueError("experts sharing an attention need equal num_heads, num_kv_heads and head_dim")
        dtype = present[0][1].dtype

        qs, ks, vs = [], [], []
        for i, x, c in present:
            lora = c.lora("attn")
            if c.num_kv_heads == c.num_heads:
                qkv = lora_lib.Einsum(
                    shape=(3, c.num_heads, c.width, c.head_dim),
                    init_fn=nn.initializers.lecun_normal(in_axis=-2, out_axis=-1, batch_axis=(0, 1)),
                    lora=lora,
                    cpu_ops=self.cpu_ops,
                    name="qkv_einsum" + expert_suffix(i),
                )("BTD,SNDH->SBTNH", x)
                q, k, v = qkv[0], qkv[1], qkv[2]
            else:
                q = lora_lib.Einsum(
                    shape=(c.num_heads, c.width, c.head_dim),
                    init_fn=nn.initializers.lecun_normal(in_axis=-2, out_axis=-1, batch_axis=(0,)),
                    lora=lora,
                    cpu_ops=self.cpu_ops,
                    name="q_einsum" + expert_suffix(i),
                )("BTD,NDH->BTNH", x)
                kv = lora_lib.Einsum(
                    shape=(2, c.num_kv_heads, c.width, c.head_dim),
                    init_fn=nn.initializers.lecun_normal(in_axis=-2, out_axis=-1, batch_axis=(0, 1)),
                    lora=lora,
                    cpu_ops=self.cpu_ops,
                    name="kv_einsum" + expert_suffix(i),
                )("BSD,CKDH->CBSKH", x)
                k, v = kv[0], kv[1]
            qs.append(q), ks.append(k), vs.append(v)
        q, k, v = (jnp.concatenate(t, axis=1) for t in (qs, ks, vs))

        q = apply_rope(q, positions)
        q = q * jnp.asarray(head.head_dim**-0.5, dtype)
        k = apply_rope(k, positions)
        if kv_cache is not None:
            k = jnp.concatenate([kv_cache[0].astype(k.dtype), k], axis=1)
            v = jnp.concatenate([kv_cache[1].astype(v.dtype), v], axis=1)
        if attn_mask.shape[-2:] != (q.shape[1], k.shape[1]):
            raise ValueError(
                f"attention mask has shape {attn_mask.shape}; expected [B, {q.shape[1]}, {k.shape[1]}] "
                "(query tokens, cached + new key tokens)"
            )

        groups = head.num_heads // head.num_kv_heads
        q = q.reshape(*q.shape[:2], head.num_kv_heads, groups, head.head_dim)
        if not self.cpu_ops:
            logits = jnp.einsum("BTKGH,BSKH->BKGTS", q, k, preferred_element_type=jnp.float32)
            logits = jnp.where(attn_mask[:, None, None, :, :], logits, MASKED_LOGIT)
            probs = jax.nn.softmax(logits, axis=-1).astype(dtype)
            self.sow("intermediates", "attn_probs", probs)  # a no-op unless "intermediates" is mutable
            encoded = jnp.einsum("BKGTS,BSKH->BTKGH", probs, v)
        else:
            # Query tokens and the heads of a group side by side ([B, K, T, G, S]): with one key/value head
            # (every config here) q, the logits and the encoded values keep the token-major layout of the
            # projections, where the [B, K, G, T, S] order made XLA transpose each of them (and their
            # gradients) around the two attention matmuls.
            logits = jnp.einsum("BTKGH,BSKH->BKTGS", q, k, preferred_element_type=jnp.float32)
            logits = jnp.where(attn_mask[:, None, :, None, :], logits, MASKED_LOGIT)
            probs = jax.nn.softmax(logits, axis=-1).astype(dtype)
            self.sow("intermediates", "attn_probs", jnp.swapaxes(probs, 2, 3))  # [B, K, G, T, S] as documented
            encoded = jnp.einsum("BKTGS,BSKH->BTKGH", probs, v)
        encoded = encoded.reshape(*encoded.shape[:2], head.num_heads, head.head_dim)

        outs: list = [None] * len(xs)
        start = 0
        for i, x, c in present:
            end = start + x.shape[1]
            outs[i] = lora_lib.Einsum(
                shape=(c.num_heads, c.head_dim, c.width),
                init_fn=nn.initializers.lecun_normal(in_axis=(-3, -2), out_axis=-1),
                lora=c.lora("attn"),
                cpu_ops=self.cpu_ops,
                name="attn_vec_einsum" + expert_suffix(i),
            )("BTNH,NHD->BTD", encoded[:, start:end])
            start = end
        return outs, (k, v)


class Block(nn.Module):
    """One transformer layer for all experts: (ada)RMSNorm -> joint attention -> gated residual ->
    (ada)RMSNorm -> per-expert GeGLU -> gated residual."""

    configs: Sequence[Config | None]
    cpu_ops: bool = False  # see Module.cpu_ops

    @nn.compact
    def __call__(self, xs, kv_cache, positions, attn_mask, adarms_cond):
        normed, gates = [], []
        for i, x in enumerate(xs):
            y, gate = (None, None) if x is None else RMSNorm(name="pre_attention_norm" + expert_suffix(i))(
                x, adarms_cond[i]
            )
            normed.append(y), gates.append(gate)
        attn_out, kv_cache = Attention(self.configs, self.cpu_ops, name="attn")(normed, positions, attn_mask, kv_cache)
        xs = [_gated_residual(x, y, g) for x, y, g in zip(xs, attn_out, gates, strict=True)]

        ffw_out, gates = [], []
        for i, (x, c) in enumerate(zip(xs, self.configs, strict=True)):
            y = gate = None
            if x is not None:
                y, gate = RMSNorm(name="pre_ffw_norm" + expert_suffix(i))(x, adarms_cond[i])
                y = lora_lib.FeedForward(
                    c.width, c.mlp_dim, lora=c.lora("ffn"), cpu_ops=self.cpu_ops, name="mlp" + expert_suffix(i)
                )(y)
            ffw_out.append(y), gates.append(gate)
        xs = [_gated_residual(x, y, g) for x, y, g in zip(xs, ffw_out, gates, strict=True)]
        # Per-layer hidden states, for tests and analysis: apply(..., mutable=["intermediates"]).
        self.sow("intermediates", "hidden", tuple(xs))
        return xs, kv_cache


class Module(nn.Module):
    """The multi-expert Gemma.

    Parameters (plain pytree): `embedder/input_embedding [vocab, D_0]` (expert 0 only), `layers/...` (every
    leaf with a leading depth axis), `final_norm` (+ `final_norm_i` of the other experts).
    `adarms[i]` says whether expert i is time-conditioned (adaRMSNorm) or uses plain RMSNorm.
    """

    configs: Sequence[Config | None]
    adarms: Sequence[bool]
    vocab_size: int = PALIGEMMA_VOCAB_SIZE
    embed_dtype: str = "bfloat16"
    remat: Literal["none", "nothing_saveable", "dots_saveable"] = "nothing_saveable"
    # Unroll the layer scan (True: fully). XLA's cost analysis counts a loop body once, so FLOP counts
    # need the unrolled program; the CPU configs train unrolled (TrainConfig.cpu_fast_step), the
    # rest keep the loop (faster compiles).
    unroll_layers: bool = False
    # The CPU training ops (same math; tests/training/test_cpu_step_equivalence.py): `lora.geglu`'s
    # hand-written backward and `lora.einsum`'s input-first weight gradients (custom VJPs: no forward-mode
    # autodiff through them), the attention logits in [B, K, T, G, S] order instead of [B, K, G, T, S].
    cpu_ops: bool = False

    def setup(self):
        present = [c for c in self.configs if c is not None]
        if len(self.adarms) != len(self.configs):
            raise ValueError(f"adarms has {len(self.adarms)} entries for {len(self.configs)} experts")
        if len({c.depth for c in present}) != 1:
            raise ValueError(f"all experts need the same depth, got {[c.depth for c in present]}")
        if self.configs[0] is None:
            raise ValueError("expert 0 (the VLM, which owns the token embedder) must be present")
        self.embedder_table = _Embedder(self.vocab_size, self.configs[0].width, name="embedder")
        block = Block
        if self.remat != "none":
            policy = getattr(jax.checkpoint_policies, self.remat)
            block = nn.remat(Block, prevent_cse=False, policy=policy)
        self.layers = nn.scan(
            block,
            variable_axes={"params": 0, "intermediates": 0},
            split_rngs={"params": True},
            in_axes=(0, nn.broadcast, nn.broadcast, nn.broadcast),
            length=present[0].depth,
            unroll=present[0].depth if self.unroll_layers else 1,
        )(self.configs, self.cpu_ops, name="layers")
        self.final_norms = [
            None if c is None else RMSNorm(name="final_norm" + expert_suffix(i)) for i, c in enumerate(self.configs)
        ]

    def embed(self, tokens):
        """tokens: [B, T] int -> [B, T, D_0] in embed_dtype (`table[ids] * sqrt(D_0)`)."""
        return self.embedder_table(tokens).astype(self.embed_dtype)

    def __call__(self, embedded, positions, attn_mask, adarms_cond=None, kv_cache: KVCache | None = None):
        """Runs all layers.

        embedded: per expert [B, T_i, D_i] or None (not run); positions: [B, T] int (T = sum of present T_i,
        in expert order); attn_mask: [B, T, S] bool (S = cached + T); adarms_cond: per expert [B, D_i] or None;
        kv_cache: stacked ([L, B, S_c, K, H], [L, B, S_c, K, H]) from an earlier call, or None.

        Returns (per-expert final-normed outputs [B, T_i, D_i] or None, cache ([L, B, S, K, H], ...)).
        """
        if len(embedded) != len(self.configs):
            raise ValueError(f"got inputs for {len(embedded)} experts, the model has {len(self.configs)}")
        if adarms_cond is None:
            adarms_cond = [None] * len(self.configs)
        for i, (x, c, cond, ada) in enumerate(zip(embedded, self.configs, adarms_cond, self.adarms, strict=True)):
            if x is None:
                continue
            if c is None:
                raise ValueError(f"expert {i} is absent from this model but got tokens")
            if x.ndim != 3 or x.shape[-1] != c.width:
                raise ValueError(f"expert {i} tokens have shape {x.shape}; expected [B, T, {c.width}]")
            if ada != (cond is not None):
                raise ValueError(
                    f"expert {i} {'needs' if ada else 'takes no'} an adaRMS conditioning vector"
                    f" (adarms={ada}), got {'none' if cond is None else cond.shape}"
                )
        if sum(1 for x in embedded if x is not None) == 0:
            raise ValueError("no expert has tokens")
        embedded = [None if x is None else x.astype(self.embed_dtype) for x in embedded]
        xs, kv_cache = self.layers(embedded, kv_cache, positions, attn_mask, adarms_cond)
        outs = [
            None if x is None else norm(x, cond)[0]
            for x, norm, cond in zip(xs, self.final_norms, adarms_cond, strict=True)
        ]
        return outs, kv_cache

    def init_all(self, tokens, embedded, positions, attn_mask, adarms_cond):
        """For `init` only: touches the embedder and every expert so that all parameters are created."""
        self.embed(tokens)
        return self(embedded, positions, attn_mask, adarms_cond)


class _Embedder(nn.Module):
    vocab_size: int
    width: int

    @nn.compact
    def __call__(self, tokens):
        table = self.param("input_embedding", nn.initializers.normal(), (self.vocab_size, self.width))
        x = table[(tokens,)]
        return x * jnp.sqrt(self.width).astype(x.dtype)
