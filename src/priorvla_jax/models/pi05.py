"""pi0.5: PaliGemma (SigLIP + Gemma) with a time-conditioned action expert, trained by flow matching.

Sequence: OBS = [256 SigLIP tokens per camera, in `camera_keys` order] + [`max_token_len` prompt tokens],
read by expert 0 (the VLM); ACT = H action tokens `action_in_proj(x_t)`, read by expert 1 (the action
expert, adaRMSNorm-conditioned on `time_mlp(posemb_sincos(t))`). Velocity `v = action_out_proj(ACT out)`.

Flow matching, the loss and the Euler sampler are `models/model.py`'s (`BaseModel`); the prefix runs once into
a KV cache.

The model is a plain object holding its config and linen modules; parameters are a plain pytree with
openpi's layout (`PaliGemma/img`, `PaliGemma/llm`, `action_in_proj`, `time_mlp_in`, `time_mlp_out`,
`action_out_proj`), so an openpi checkpoint loads without renaming.
"""

from __future__ import annotations

from collections.abc import Mapping
import dataclasses
import math
import re

import flax.linen as nn
import jax
import jax.numpy as jnp

from priorvla_jax.models import gemma, siglip
from priorvla_jax.models import model as model_lib
from priorvla_jax.models import token_groups as tg
from priorvla_jax.models.cameras import MODEL_CAMERAS
from priorvla_jax.models.observation import Observation

DEFAULT_CAMERAS = MODEL_CAMERAS  # the default `camera_keys`


@dataclasses.dataclass(frozen=True)
class Pi05Config:
    paligemma_variant: str = "gemma_2b"  # the VLM's gemma config (gemma.get_config name; "_lora" adds LoRA)
    action_expert_variant: str = "gemma_300m"  # the action expert's gemma config
    siglip_variant: str = "So400m/14"  # the vision tower's SigLIP config
    vocab_size: int = gemma.PALIGEMMA_VOCAB_SIZE  # token embedding rows (the tokenizer's vocabulary)
    dtype: str = "bfloat16"  # activation dtype; parameters keep their own dtype
    action_dim: int = 32  # padded state/action width
    action_horizon: int = 50  # H, actions per chunk
    max_token_len: int = 200  # prompt tokens (padded / truncated to this)
    camera_keys: tuple[str, ...] = DEFAULT_CAMERAS  # image inputs, in token order
    image_resolution: tuple[int, int] = (224, 224)  # (height, width) the model sees
    remat: str = "nothing_saveable"  # "none" | jax.checkpoint_policies name
    # Fully unrolled layer loops: XLA's cost analysis counts a loop body once, so FLOP counts need them, and
    # on the CPU the unrolled step is faster at these narrow widths (no per-layer slicing of the stacked
    # weights and residuals; docs/training.md, "Where a CPU step's time goes").
    unroll_layers: bool = False
    # The CPU training ops (the patch embedding as a matmul, the GeGLU's hand-written backward, input-first
    # weight gradients, [B, K, T, G, S] attention logits), same math: tests/training/
    # test_cpu_step_equivalence.py trains with and without them and compares. Custom VJPs, so no
    # forward-mode autodiff through them: the train step turns them on (TrainConfig.cpu_fast_step).
    cpu_ops: bool = False

    @property
    def vlm(self) -> gemma.Config:
        return gemma.get_config(self.paligemma_variant)

    @property
    def action_expert(self) -> gemma.Config:
        return gemma.get_config(self.action_expert_variant)

    @property
    def siglip(self) -> siglip.Config:
        return siglip.get_config(self.siglip_variant)

    @property
    def tokens_per_image(self) -> int:
        p = self.siglip.patch_size
        h, w = self.image_resolution
        if h % p or w % p:
            raise ValueError(f"image_resolution {self.image_resolution} is not a multiple of the patch size {p}")
        return (h // p) * (w // p)

    @property
    def prefix_len(self) -> int:
        return len(self.camera_keys) * self.tokens_per_image + self.max_token_len


# ---------------------------------------------------------------------------------------------------------
# Small pieces shared by pi0.5 and PriorVLA.


def posemb_sincos(t, dim: int, min_period: float = 4e-3, max_period: float = 4.0):
    """t: [B] -> [B, dim] = [sin, cos] of t * 2 pi / period, periods log-spaced in [min, max]."""
    if dim % 2:
        raise ValueError(f"sin-cos embedding needs an even width, got {dim}")
    fraction = jnp.linspace(0.0, 1.0, dim // 2)
    period = min_period * (max_period / min_period) ** fraction
    angle = jnp.einsum("b,f->bf", t, 1.0 / period * 2 * jnp.pi, precision=jax.lax.Precision.HIGHEST)
    return jnp.concatenate([jnp.sin(angle), jnp.cos(angle)], axis=-1)


def linear(p, x):
    """`x @ kernel + bias` in the promoted dtype of (x, kernel, bias), as openpi's nnx.Linear."""
    dtype = jnp.result_type(x.dtype, p["kernel"].dtype, p["bias"].dtype)
    return jnp.dot(x.astype(dtype), p["kernel"].astype(dtype)) + p["bias"].astype(dtype)


def init_linear(rng, d_in: int, d_out: int):
    """nnx.Linear's initialisers: LeCun-normal kernel [d_in, d_out], zero bias [d_out]."""
    return {
        "kernel": nn.initializers.lecun_normal()(rng, (d_in, d_out), jnp.float32),
        "bias": jnp.zeros((d_out,), jnp.float32),
    }


def init_action_projections(rng, action_dim: int, width: int, suffix: str = "") -> dict:
    """`action_in_proj`, `time_mlp_in`, `time_mlp_out`, `action_out_proj` (names + suffix)."""
    r = jax.random.split(rng, 4)
    return {
        "action_in_proj" + suffix: init_linear(r[0], action_dim, width),
        "time_mlp_in" + suffix: init_linear(r[1], width, width),
        "time_mlp_out" + suffix: init_linear(r[2], width, width),
        "action_out_proj" + suffix: init_linear(r[3], width, action_dim),
    }


def embed_actions(params, x_t, time, suffix: str = ""):
    """x_t: [B, H, A], time: [B] -> (action tokens [B, H, D], adaRMS conditioning [B, D])."""
    tokens = linear(params["action_in_proj" + suffix], x_t)
    width = params["time_mlp_in" + suffix]["kernel"].shape[0]
    cond = posemb_sincos(time, width)
    cond = nn.swish(linear(params["time_mlp_in" + suffix], cond))
    cond = nn.swish(linear(params["time_mlp_out" + suffix], cond))
    return tokens, cond


LORA_LEAF = re.compile(r"(^|_)lora_[ab]$")
# The expert of an LLM leaf: `_<i>` at the end of a path component (`q_einsum_1`, `mlp_2`); none: expert 0.
EXPERT_SUFFIX = re.compile(r"_(\d+)$")
# pi0.5's action-expert projections (top level; PriorVLA's Adaptation Expert has them again with `_2`).
ACTION_PROJECTIONS = ("action_in_proj", "time_mlp_in", "time_mlp_out", "action_out_proj")


def llm_expert_of(path: str) -> int:
    """The expert index of a `PaliGemma/llm/...` leaf: the first `_<i>` suffix below `llm`, else 0 (the VLM)."""
    for part in path.split("/")[2:]:
        m = EXPERT_SUFFIX.search(part)
        if m:
            return int(m.group(1))
    return 0


def is_lora_path(path: str) -> bool:
    """LoRA factors, as openpi names them: `.../<einsum>/lora_{a,b}`, `.../mlp*/<weight>_lora_{a,b}`."""
    return bool(LORA_LEAF.search(path.rsplit("/", 1)[-1]))


def init_lora_leaves(config: Pi05Config, shapes: Mapping[str, tuple[int, ...]], rng) -> dict:
    """Fresh LoRA factors {path: float32 array} for the given LLM paths, drawn as the modules draw them:
    their expert's LoRAConfig initialiser (openpi: A and B both N(0, 0.01^2)), one key per leaf.

    This is what a plain pi0.5 checkpoint (openpi's pi05_base, our shipped bases) lacks under a LoRA
    model; drawing only these leaves avoids initialising a second full model to take them from.
    """
    out = {}
    for i, path in enumerate(sorted(shapes)):
        parts = path.split("/")
        if parts[:2] != ["PaliGemma", "llm"] or not is_lora_path(path):
            raise ValueError(f"{path!r} is not a LoRA leaf of the LLM")
        expert = llm_expert_of(path)
        gemma_config = config.vlm if expert == 0 else config.action_expert
        lora = gemma_config.lora("attn" if "attn" in parts else "ffn")
        if lora is None:
            raise ValueError(f"{path!r}: expert {expert} of this config has no LoRA")
        out[path] = lora.init_fn(jax.random.fold_in(rng, i), tuple(shapes[path]), jnp.float32)
    return out


def cast_floating(params, dtype):
    """Casts every floating leaf to dtype (None: unchanged)."""
    if dtype is None:
        return params
    return jax.tree.map(lambda x: x.astype(dtype) if jnp.issubdtype(x.dtype, jnp.floating) else x, params)


class Pi05(model_lib.BaseModel):
    """pi0.5 (openpi's `Pi0Config(pi05=True)`), functional: every method takes the parameter tree."""

    groups = tg.PI05_GROUPS

    def __init__(self, config: Pi05Config):
        self.config = self.base_config = config
        c = config
        self.llm, self.img = build_modules(c, experts=(c.vlm, c.action_expert))

    # -- parameters --------------------------------------------------------------------------------------

    def init(self, rng) -> dict:
        """A fresh parameter tree (float32) with openpi's initialisers."""
        c = self.config
        img_rng, llm_rng, proj_rng = jax.random.split(rng, 3)
        img = self.img.init(img_rng, jnp.zeros((1, *c.image_resolution, 3), jnp.float32))["params"]
        llm = init_llm(self.llm, llm_rng, [True, True])
        return {"PaliGemma": {"img": img, "llm": llm}, **init_action_projections(proj_rng, c.action_dim, c.action_expert.width)}

    # -- forward pieces ----------------------------------------------------------------------------------

    def embed_prefix(self, params, obs: Observation):
        """-> (OBS tokens [B, P, D_vlm] in dtype, valid [B, P] bool)."""
        return embed_observation(self.img, self.llm, params, obs, self.config)

    def forward(self, params, obs: Observation, x_t, time, *, collect_hidden=False) -> dict:
        """One joint pass. x_t: [B, H, A], time: [B] -> {"v_t" [B, H, A], "prefix_out" [B, P, D_vlm],
        "suffix_out" [B, H, D_ae]}; with collect_hidden also "layers": {OBS: [L, B, P, D_vlm],
        ACT: [L, B, H, D_ae]} (hidden states after every layer)."""
        self.check_observation(obs)
        prefix, obs_valid = self.embed_prefix(params, obs)
        act, cond = embed_actions(params, x_t, time)
        layout = tg.make_layout(self.groups, {tg.OBS: prefix.shape[1], "ACT": act.shape[1]})
        args = ([prefix, act], tg.positions(layout, obs_valid), tg.attention_mask(layout, obs_valid), [None, cond])
        llm_params = {"params": params["PaliGemma"]["llm"]}
        result = {}
        if collect_hidden:
            ((prefix_out, suffix_out), _), variables = self.llm.apply(llm_params, *args, mutable=["intermediates"])
            obs_layers, act_layers = variables["intermediates"]["layers"]["hidden"][0]
            result["layers"] = {tg.OBS: obs_layers, "ACT": act_layers}
        else:
            (prefix_out, suffix_out), _ = self.llm.apply(llm_params, *args)
        v_t = linear(params["action_out_proj"], suffix_out)
        return {"v_t": v_t, "prefix_out": prefix_out, "suffix_out": suffix_out, **result}

    def prefill(self, params, obs: Observation) -> dict:
        """The prefix pass: OBS into the KV cache. -> context for `denoise_velocity`."""
        c = self.config
        self.check_observation(obs)
        prefix, obs_valid = self.embed_prefix(params, obs)
        layout = tg.make_layout(self.groups, {tg.OBS: prefix.shape[1], "ACT": c.action_horizon})
        pos, mask = tg.positions(layout, obs_valid), tg.attention_mask(layout, obs_valid)
        pre, step = layout.stage_span("prefix"), layout.stage_span("step")
        _, kv_cache = self.llm.apply({"params": params["PaliGemma"]["llm"]}, [prefix, None], pos[:, pre], mask[:, pre, pre])
        return {"kv_cache": kv_cache, "positions": pos[:, step], "mask": mask[:, step, :]}

    def denoise_velocity(self, params, context: dict, x_t, t):
        """One denoising step's velocity [B, H, A] at x_t and scalar time t, reading the KV cache."""
        b = x_t.shape[0]
        act, cond = embed_actions(params, x_t, jnp.broadcast_to(t, (b,)))
        (_, out), _ = self.llm.apply(
            {"params": params["PaliGemma"]["llm"]},
            [None, act],
            context["positions"],
            context["mask"],
            [None, cond],
            kv_cache=context["kv_cache"],
        )
        return linear(params["action_out_proj"], out)


def build_modules(c: Pi05Config, experts) -> tuple[gemma.Module, siglip.Module]:
    """The shared linen modules: a Gemma over `experts` (expert 0 the VLM with plain RMSNorm, the others
    adaRMS-conditioned action experts; None = absent) and SigLIP with a head to the VLM width."""
    for e in experts[1:]:
        if e is not None and (e.num_heads, e.head_dim) != (c.vlm.num_heads, c.vlm.head_dim):
            raise ValueError("VLM and action experts must share num_heads and head_dim (joint attention)")
    llm = gemma.Module(
        configs=tuple(experts),
        adarms=(False, *([True] * (len(experts) - 1))),
        vocab_size=c.vocab_size,
        embed_dtype=c.dtype,
        remat=c.remat,
        unroll_layers=c.unroll_layers,
        cpu_ops=c.cpu_ops,
    )
    img = siglip.Module(
        c.siglip, num_classes=c.vlm.width, dtype_mm=c.dtype, remat=c.remat, unroll_layers=c.unroll_layers,
        cpu_ops=c.cpu_ops,
    )
    return llm, img


def init_llm(llm: gemma.Module, rng, run_expert) -> dict:
    """Creates all LLM parameters by one call with a token of every expert present in `llm.configs`."""
    embedded, cond = [], []
    for c, ada, run in zip(llm.configs, llm.adarms, run_expert, strict=True):
        present = c is not None and run
        embedded.append(jnp.zeros((1, 1, c.width), jnp.float32) if present else None)
        cond.append(jnp.zeros((1, c.width), jnp.float32) if present and ada else None)
    t = sum(1 for e in embedded if e is not None)
    return llm.init(
        rng,
        jnp.zeros((1, 1), jnp.int32),
        embedded,
        jnp.zeros((1, t), jnp.int32),
        jnp.ones((1, t, t), bool),
        cond,
        method=gemma.Module.init_all,
    )["params"]


def embed_observation(img: siglip.Module, llm: gemma.Module, params, obs: Observation, config: Pi05Config):
    """SigLIP tokens of every camera (in `camera_keys` order), then prompt embeddings.

    -> (tokens [B, P, D_vlm] in the activation dtype, valid [B, P] bool). All cameras go through SigLIP in
    one batch; a masked camera is still encoded (as openpi does) but its tokens are invalid.
    """
    keys = config.camera_keys
    b = obs.tokenized_prompt.shape[0]
    images = jnp.concatenate([obs.images[k] for k in keys], axis=0)  # [n_cam * B, H, W, 3]
    image_tokens = img.apply({"params": params["PaliGemma"]["img"]}, images)  # [n_cam * B, N, D]
    n = image_tokens.shape[1]
    image_tokens = image_tokens.reshape(len(keys), b, n, -1).transpose(1, 0, 2, 3).reshape(b, len(keys) * n, -1)
    image_valid = jnp.repeat(jnp.stack([obs.image_masks[k] for k in keys], axis=1), n, axis=1)  # [B, n_cam*N]
    text = llm.apply({"params": params["PaliGemma"]["llm"]}, obs.tokenized_prompt, method=gemma.Module.embed)
    tokens = jnp.concatenate([image_tokens.astype(text.dtype), text], axis=1)
    valid = jnp.concatenate([image_valid, obs.tokenized_prompt_mask.astype(bool)], axis=1)
    return tokens, valid


def count_params(tree) -> int:
    return int(sum(math.prod(x.shape) for x in jax.tree.leaves(tree)))
