"""LoRA-capable einsums, with openpi's parameter names.

A LoRA weight of shape `[..., d_in, d_out]` gets `lora_a [..., d_in, rank]` and `lora_b [..., rank, d_out]`
(the last two axes of the base weight, as openpi's `LoRAConfig.axes = (-2, -1)`); the update is
`scale * (x @ a) @ b` with `scale = alpha / rank` (or `alpha / sqrt(rank)` with rank-stabilised LoRA).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re

import flax.linen as nn
import jax
import jax.numpy as jnp

# The einsum label reserved for the LoRA rank; must not occur in any model equation.
_RANK_LABEL = "L"


@dataclasses.dataclass(frozen=True)
class LoRAConfig:
    rank: int
    alpha: float = 1.0
    init_stddev: float = 0.01
    rslora: bool = False

    @property
    def scaling(self) -> float:
        return self.alpha / math.sqrt(self.rank) if self.rslora else self.alpha / self.rank

    @property
    def init_fn(self) -> nn.initializers.Initializer:
        return nn.initializers.normal(stddev=self.init_stddev)


def lora_equations(eqn: str) -> tuple[str, str]:
    """Splits `x,w->y` into `x,a->t` and `t,b->y`, where `a` is `w` with its output label (last) replaced
    by the rank label and `b` is `w` with its input label (second to last) replaced by it.

    E.g. `BTD,NDH->BTNH` gives `BTD,NDL->BTNL` and `BTNL,NLH->BTNH`. As in openpi, labels of `w` other than
    the last two stay in both factors (so `BTNH,NHD->BTD` gives `BTNH,NHL->BTL` and `BTL,NLD->BTD`).
    """
    m = re.fullmatch(r"([A-Za-z.]+),([A-Za-z]+)->([A-Za-z.]+)", eqn)
    if m is None:
        raise ValueError(f"unsupported einsum equation for LoRA: {eqn!r}")
    x, w, y = m.groups()
    if _RANK_LABEL in eqn:
        raise ValueError(f"einsum equation {eqn!r} already uses the LoRA rank label {_RANK_LABEL!r}")
    w_out = w[-1]
    a = w[:-1] + _RANK_LABEL
    t = y.replace(w_out, _RANK_LABEL)
    b = w[:-2] + _RANK_LABEL + w_out
    return f"{x},{a}->{t}", f"{t},{b}->{y}"


class Einsum(nn.Module):
    """`einsum(eqn, x, w)` with an optional LoRA update; computes in the dtype of `x`.

    Parameters: `w` of `shape`; with LoRA also `lora_a`, `lora_b`.
    """

    shape: tuple[int, ...]
    init_fn: nn.initializers.Initializer = nn.initializers.zeros
    lora: LoRAConfig | None = None
    cpu_ops: bool = False  # `einsum`'s weight gradient instead of autodiff's (same math; training on the CPU)

    @nn.compact
    def __call__(self, eqn: str, x):
        dtype = x.dtype
        w = self.param("w", self.init_fn, self.shape)
        y = (einsum if self.cpu_ops else jnp.einsum)(eqn, x, w.astype(dtype))
        if self.lora is not None:
            shape_a = (*self.shape[:-1], self.lora.rank)
            shape_b = (*self.shape[:-2], self.lora.rank, self.shape[-1])
            a = self.param("lora_a", self.lora.init_fn, shape_a)
            b = self.param("lora_b", self.lora.init_fn, shape_b)
            eqn_a, eqn_b = lora_equations(eqn)
            delta = jnp.einsum(eqn_b, jnp.einsum(eqn_a, x, a.astype(dtype)), b.astype(dtype))
            y = y + delta * self.lora.scaling
        return y


_GELU_C = math.sqrt(2.0 / math.pi)


def _gelu_tanh(x):
    """`nn.gelu(x, approximate=True)`'s formula, and the tanh it needs for its derivative."""
    t = jnp.tanh(_GELU_C * (x + 0.044715 * x**3))
    return 0.5 * x * (1.0 + t), t


@jax.custom_vjp
def geglu(gate, up):
    """`gelu_tanh(gate) * up`, elementwise; [..., F] x [..., F] -> [..., F].

    The same function as autodiff of `nn.gelu(gate, approximate=True) * up`, with a hand-written backward
    that keeps only (gate, up) and recomputes the tanh: autodiff saves six [B, T, F] intermediates of the
    forward and XLA's CPU backend fuses the elementwise backward that reads them into the transpose its
    weight-gradient matmul wants, a strided pass that was the largest non-matmul cost of the CPU train step
    (docs/training.md, profile).
    """
    return _gelu_tanh(gate)[0] * up


def _geglu_fwd(gate, up):
    return geglu(gate, up), (gate, up)


def _geglu_bwd(res, g):
    gate, up = res
    gelu, t = _gelu_tanh(gate)
    # d/dx [0.5 x (1 + tanh(u))] with u = c (x + 0.044715 x^3).
    dgelu = 0.5 * (1.0 + t) + 0.5 * gate * (1.0 - t * t) * _GELU_C * (1.0 + 3 * 0.044715 * gate * gate)
    return g * up * dgelu, g * gelu


geglu.defvjp(_geglu_fwd, _geglu_bwd)


@functools.partial(jax.custom_vjp, nondiff_argnums=(0,))
def einsum(eqn: str, x, w):
    """`jnp.einsum(eqn, x, w)` (`x,w->y`, w a weight) whose weight gradient is `einsum("x,y->w", x, g)`, x first.

    The same products and sums as autodiff's, which writes the weight gradient as `g^T x` (then transposes
    the small result): XLA's CPU backend then transposes g, the wider operand, and fuses the elementwise
    pass that produces g (the GeGLU's backward, tanh and all) into that strided transpose; with x first it
    transposes x, a plain copy of the narrower input (docs/training.md, profile).
    """
    return jnp.einsum(eqn, x, w)


def _einsum_fwd(eqn, x, w):
    return jnp.einsum(eqn, x, w), (x, w)


def _einsum_bwd(eqn, res, g):
    x, w = res
    xs, rest = eqn.split(",")
    ws, ys = rest.split("->")
    return jnp.einsum(f"{ys},{ws}->{xs}", g, w).astype(x.dtype), jnp.einsum(f"{xs},{ys}->{ws}", x, g).astype(w.dtype)


einsum.defvjp(_einsum_fwd, _einsum_bwd)


def dot_general(lhs, rhs, dimension_numbers, precision=None, preferred_element_type=None):
    """`lax.dot_general` (no batch dimensions) through `einsum`: flax's `nn.Dense` / `nn.DenseGeneral`
    `dot_general=` argument, so SigLIP's layers get `einsum`'s weight gradient too. precision and
    preferred_element_type must be left at their defaults (as flax's layers pass them here)."""
    (lc, rc), (lb, rb) = dimension_numbers
    if lb or rb or precision is not None or preferred_element_type is not None:
        raise ValueError("lora.dot_general supports contractions without batch dimensions, default precision only")
    letters = iter("abcdefghijklmnopqrstuvwxyz")
    x = [next(letters) for _ in range(lhs.ndim)]
    w = [x[lc[list(rc).index(i)]] if i in rc else next(letters) for i in range(rhs.ndim)]
    y = [a for i, a in enumerate(x) if i not in lc] + [a for i, a in enumerate(w) if i not in rc]
    return einsum(f"{''.join(x)},{''.join(w)}->{''.join(y)}", lhs, rhs)


class FeedForward(nn.Module):
    """GeGLU feed-forward: `linear(gelu_tanh(x @ gating[0]) * (x @ gating[1]))`.

    Parameters: `gating_einsum [2, D, F]`, `linear [F, D]`; with LoRA `gating_einsum_lora_{a,b}`,
    `linear_lora_{a,b}` (openpi's names).
    """

    features: int
    hidden_dim: int
    lora: LoRAConfig | None = None
    # `geglu` and `einsum` instead of autodiff of `nn.gelu(gate) * up` and of einsum (same math; training on
    # the CPU: custom VJPs, so not for forward-mode autodiff).
    cpu_ops: bool = False

    @nn.compact
    def __call__(self, x):
        """x: [B, T, D] -> [B, T, D], computed in x.dtype."""
        gating = self.param(
            "gating_einsum",
            nn.initializers.lecun_normal(in_axis=-2, out_axis=-1, batch_axis=(0,)),
            (2, self.features, self.hidden_dim),
        )
        linear = self.param(
            "linear", nn.initializers.lecun_normal(in_axis=-2, out_axis=-1), (self.hidden_dim, self.features)
        )
        gating_lora = linear_lora = None
        if self.lora is not None:
            r, init = self.lora.rank, self.lora.init_fn
            gating_lora = (
                self.param("gating_einsum_lora_a", init, (2, self.features, r)),
                self.param("gating_einsum_lora_b", init, (2, r, self.hidden_dim)),
            )
            linear_lora = (
                self.param("linear_lora_a", init, (self.hidden_dim, r)),
                self.param("linear_lora_b", init, (r, self.features)),
            )

        gate = self._dot(x, gating[0], None if gating_lora is None else (gating_lora[0][0], gating_lora[1][0]))
        up = self._dot(x, gating[1], None if gating_lora is None else (gating_lora[0][1], gating_lora[1][1]))
        hidden = geglu(gate, up) if self.cpu_ops else nn.gelu(gate, approximate=True) * up
        return self._dot(hidden, linear, linear_lora)

    def _dot(self, x, w, lora_ab):
        dtype = x.dtype
        y = (einsum if self.cpu_ops else jnp.einsum)("btd,df->btf", x, w.astype(dtype))
        if lora_ab is not None:
            a, b = lora_ab
            delta = jnp.einsum("btr,rf->btf", jnp.einsum("btd,dr->btr", x, a.astype(dtype)), b.astype(dtype))
            y = y + delta * self.lora.scaling
        return y
