"""PriorVLA: Dual Action Experts and Expert Queries on pi0.5 (paper §3, Appendix A; docs/architecture.md).

Three experts share one attention: 0 = the VLM (`PaliGemma/llm`, no suffix), 1 = the frozen Prior Expert
(PE, suffix `_1`, the pretrained action expert), 2 = the trainable Adaptation Expert (AE, suffix `_2`, a
copy). Six token groups, one table (`GROUPS` below); the attention mask and positions follow from it.
Both action experts read the same noisy chunk x_t, each through its own projections and time MLP; only
the AE's velocity is decoded and drives the Euler trajectory. The PE's output (its `final_norm_1` and
`action_out_proj`) is on no path.

Ablations edit the table: a query count of 0 removes its group; when no other expert reads the PE (no
Motor Queries) the PE groups are dropped and the PE is not run at all.

Parameters: pi0.5's tree (the PE = the pretrained action expert and its `action_in_proj`, `time_mlp_in`,
`time_mlp_out`, unused `action_out_proj`), plus `PaliGemma/llm/..._2`, `action_in_proj_2`,
`time_mlp_in_2`, `time_mlp_out_2`, `action_out_proj_2`, and `scene_queries [n_sq, D_vlm]`,
`motor_queries [n_mq, D_pe]`, `action_queries [n_aq, D_ae]` (absent when the count is 0).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from priorvla_jax.models import model as model_lib
from priorvla_jax.models import pi05, tree_paths
from priorvla_jax.models import token_groups as tg
from priorvla_jax.models.observation import Observation

VLM, PE, AE = 0, 1, 2  # expert indices, fixed in every variant
NUM_EXPERTS = 3  # the Gemma runs three experts (PE weights may be absent: None)
QUERY_STDDEV = 0.02


def priorvla_groups(horizon: int) -> tg.GroupTable:
    """The six-group table (docs/architecture.md, "One table"). Positions: P = valid OBS tokens; N1, N2 get pi0.5's action positions."""
    G = tg.TokenGroup
    return tg.GroupTable(
        (
            G(tg.OBS, expert=VLM, stage="prefix", position_offset=None, attends=(tg.OBS,)),
            G("SQ", expert=VLM, stage="prefix", position_offset=0, attends=(tg.OBS, "SQ")),
            G("N1", expert=PE, stage="step", position_offset=0, attends=(tg.OBS, "N1")),
            G("MQ", expert=PE, stage="step", position_offset=horizon, attends=("N1", "MQ")),
            G("AQ", expert=AE, stage="step", position_offset=horizon, attends=(tg.OBS, "SQ", "MQ", "AQ", "N2")),
            G("N2", expert=AE, stage="step", position_offset=0, attends=(tg.OBS, "SQ", "MQ", "AQ", "N2")),
        )
    )


@dataclasses.dataclass(frozen=True)
class PriorVLAConfig:
    base: pi05.Pi05Config = pi05.Pi05Config()  # the pi0.5 model the experts come from
    n_sq: int = 32  # Scene Queries (0: none, the w/o-SQ ablation)
    n_mq: int = 16  # Motor Queries, the AE's reads of the PE (0: none; the PE is then not run)
    n_aq: int = 16  # Action Queries (0: none, the w/o-AQ ablation)
    # Where the PE comes from: the pretrained action expert, re-drawn at random from `random_pe_seed`
    # (the Random-PE ablation, `random_prior_expert`), or no PE at all (w/o PE: no `_1` weights, no MQ).
    prior_expert: Literal["pretrained", "random", "none"] = "pretrained"
    random_pe_seed: int = 0  # seed of the Random-PE re-draw
    trainable_prior_expert: bool = False  # train the PE and its projections too (the Trainable-PE ablation)
    trainable_vision: bool = True  # train SigLIP (False: the Frozen-ViT ablation)
    # A diagnostic, not in the paper: train the VLM's token embeddings (`embedder/input_embedding`, reported as
    # `embedder`); the rest of the VLM stays frozen. Shows whether prompt word pieces that the base never trained
    # (a tiny base's frozen embedder holds them at their random init) are what limits the adaptation.
    trainable_embedder: bool = False

    def __post_init__(self):
        for name in ("n_sq", "n_mq", "n_aq"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.prior_expert == "none" and self.n_mq:
            raise ValueError(f"prior_expert='none' has no Motor Queries; set n_mq=0 (got {self.n_mq})")
        if self.prior_expert == "none" and self.trainable_prior_expert:
            raise ValueError("prior_expert='none' cannot have a trainable prior expert")

    @property
    def has_pe_weights(self) -> bool:
        return self.prior_expert != "none"

    def group_table(self) -> tg.GroupTable:
        table = priorvla_groups(self.base.action_horizon)
        drop = [g for g, n in (("SQ", self.n_sq), ("MQ", self.n_mq), ("AQ", self.n_aq)) if n == 0]
        table = table.without(*drop)
        if not table.readers_of(PE):  # nothing reads the PE: do not run it
            table = table.without(*(g.name for g in table.groups if g.expert == PE))
        return table


def priorvla_lengths(config: PriorVLAConfig) -> dict[str, int]:
    h = config.base.action_horizon
    return {tg.OBS: config.base.prefix_len, "SQ": config.n_sq, "N1": h, "MQ": config.n_mq, "AQ": config.n_aq, "N2": h}


_JOINT = ("prefix", "step")  # a joint pass: per expert, the prefix groups then the step groups
_QUERY_OF_GROUP = {"SQ": ("scene_queries", VLM), "MQ": ("motor_queries", PE), "AQ": ("action_queries", AE)}


def is_prior_expert_path(path: str) -> bool:
    """Leaves of the PE: LLM leaves with a `_1` component, and the un-suffixed action projections."""
    parts = path.split("/")
    if parts[:2] == ["PaliGemma", "llm"]:
        return any(p.endswith("_1") for p in parts[2:])
    return parts[0] in pi05.ACTION_PROJECTIONS


def _as_adaptation_path(path: str) -> str:
    """PE path -> the AE's path (`_1` -> `_2`; top-level projections get `_2`)."""
    parts = path.split("/")
    if parts[0] in pi05.ACTION_PROJECTIONS:
        return "/".join([parts[0] + "_2", *parts[1:]])
    return "/".join(p[:-2] + "_2" if i >= 2 and p.endswith("_1") else p for i, p in enumerate(parts))


def random_prior_expert(pretrained: dict, seed: int) -> dict:
    """The Random-PE ablation's frozen branch (docs/architecture.md, "Parameters"): each PE leaf drawn N(mean, s^2) with the mean
    and standard deviation s of the pretrained leaf it replaces (over all its elements), so the random
    branch works at the pretrained one's scale. A fresh model's initialisers would not do: openpi
    zero-initialises the adaRMS modulation, which makes every PE layer the identity (MQ would read
    constants). A constant leaf has no spread to match (a from-scratch base's zero modulation kernels and
    biases); it gets what `nondegenerate` (`priorvla_jax.tiny_checkpoint`) draws: kernels N(0, 1/fan_in), biases N(0, 0.05^2),
    scales c + N(0, 0.1^2). Only the PE's own leaves are drawn (one key per leaf, from `seed`).
    """
    key = jax.random.key(seed)
    out = {}
    for i, path in enumerate(sorted(pretrained)):
        x = jnp.asarray(pretrained[path])
        x32 = x.astype(jnp.float32)
        noise = jax.random.normal(jax.random.fold_in(key, i), x.shape, jnp.float32)
        mean, std = jnp.mean(x32), jnp.std(x32)
        if path.endswith("/kernel") and x.ndim >= 2:
            constant_case = noise / np.sqrt(x.shape[-2])
        elif path.endswith("/bias"):
            constant_case = 0.05 * noise
        else:
            constant_case = mean + 0.1 * noise
        # jnp.where, not a Python branch: this also runs under jax.eval_shape (param_shapes).
        out[path] = jnp.where(std > 0, mean + std * noise, constant_case).astype(x.dtype)
    return out


class PriorVLA(model_lib.BaseModel):
    """The PriorVLA model, functional: every method takes the parameter tree."""

    def __init__(self, config: PriorVLAConfig, groups: tg.GroupTable | None = None):
        """groups: the token-group table; defaults to the config's (tests pass edited tables to probe
        single paths, e.g. the full table without MQ but with N1 still run)."""
        self.config = config
        self.base_config = b = config.base
        self.groups = config.group_table() if groups is None else groups
        all_lengths = priorvla_lengths(config)
        self.lengths = {g: all_lengths[g] for g in self.groups.names}
        if any(g.expert == PE for g in self.groups.groups) and not config.has_pe_weights:
            raise ValueError("the token groups use the Prior Expert, but prior_expert='none'")
        pe = b.action_expert if config.has_pe_weights else None
        self.llm, self.img = pi05.build_modules(b, experts=(b.vlm, pe, b.action_expert))
        self.pi05 = pi05.Pi05(b)  # the base model: the source of initial weights and the reference

    # -- parameters --------------------------------------------------------------------------------------

    def init_from_pi05(self, pi05_params, rng) -> dict:
        """PriorVLA parameters from a pi0.5 tree (e.g. an openpi checkpoint): PE = the pretrained action
        expert and its projections, AE = a copy, queries N(0, 0.02); Random PE / no PE as configured."""
        c = self.config
        flat = dict(tree_paths.flatten(pi05_params))
        pe_paths = [p for p in flat if is_prior_expert_path(p)]
        out = {p: v for p, v in flat.items() if not is_prior_expert_path(p)}
        for p in pe_paths:
            out[_as_adaptation_path(p)] = jnp.array(flat[p], copy=True)
        if c.prior_expert == "pretrained":
            out.update({p: flat[p] for p in pe_paths})
        elif c.prior_expert == "random":
            out.update(random_prior_expert({p: flat[p] for p in pe_paths}, c.random_pe_seed))
        widths = {VLM: c.base.vlm.width, PE: c.base.action_expert.width, AE: c.base.action_expert.width}
        keys = jax.random.split(rng, len(_QUERY_OF_GROUP))
        for key, (group, (name, expert)) in zip(keys, _QUERY_OF_GROUP.items(), strict=True):
            n = {"SQ": c.n_sq, "MQ": c.n_mq, "AQ": c.n_aq}[group]
            if n:
                out[name] = QUERY_STDDEV * jax.random.normal(key, (n, widths[expert]), jnp.float32)
        return tree_paths.unflatten(out)

    def init(self, rng) -> dict:
        """Fresh parameters: a fresh pi0.5 tree turned into PriorVLA's (AE = copy of the fresh PE)."""
        base_rng, query_rng = jax.random.split(rng)
        return self.init_from_pi05(self.pi05.init(base_rng), query_rng)

    # -- forward pieces ----------------------------------------------------------------------------------

    def _queries(self, params, group: str, batch: int):
        name, _ = _QUERY_OF_GROUP[group]
        q = params[name]
        return jnp.broadcast_to(q[None], (batch, *q.shape))

    def embed_prefix(self, params, obs: Observation):
        """-> ({OBS: [B, P, D], SQ: [B, n_sq, D]}, obs_valid [B, P])."""
        obs_tokens, obs_valid = pi05.embed_observation(self.img, self.llm, params, obs, self.config.base)
        tokens = {tg.OBS: obs_tokens}
        if "SQ" in self.lengths:
            tokens["SQ"] = self._queries(params, "SQ", obs_tokens.shape[0]).astype(obs_tokens.dtype)
        return tokens, obs_valid

    def embed_step(self, params, x_t, time):
        """x_t: [B, H, A], time: [B] -> (step-group tokens {N1, MQ, AQ, N2}, adaRMS conds per expert).

        N1 = action_in_proj(x_t) (the PE's own projection), N2 = action_in_proj_2(x_t); each expert is
        conditioned on its own time MLP.
        """
        b = x_t.shape[0]
        conds = [None] * NUM_EXPERTS
        tokens = {}
        n2, conds[AE] = pi05.embed_actions(params, x_t, time, suffix="_2")
        if "N1" in self.lengths:
            tokens["N1"], conds[PE] = pi05.embed_actions(params, x_t, time)
        for g in ("MQ", "AQ"):
            if g in self.lengths:
                tokens[g] = self._queries(params, g, b)
        tokens["N2"] = n2
        return tokens, conds

    def transformer(self, params, prefix_tokens, step_tokens, obs_valid, conds, *, collect_hidden=False):
        """The joint pass over all groups (no KV cache).

        -> ({group: final hidden [B, n, D]}, None or, with collect_hidden, {"hidden": {group: hidden after
        every layer [L, B, n, D]}, "attn_probs": [L, B, K, G, T, T] over the joint sequence}).
        """
        layout = tg.make_layout(self.groups, self.lengths)
        tokens = {**prefix_tokens, **step_tokens}
        embedded = [
            jnp.concatenate([t for t in pair if t is not None], axis=1) if any(t is not None for t in pair) else None
            for pair in zip(
                tg.tokens_per_expert(layout, "prefix", tokens, NUM_EXPERTS),
                tg.tokens_per_expert(layout, "step", tokens, NUM_EXPERTS),
                strict=True,
            )
        ]
        conds = [None if e is None else c for e, c in zip(embedded, conds, strict=True)]
        args = (embedded, tg.positions(layout, obs_valid), tg.attention_mask(layout, obs_valid), conds)
        llm_params = {"params": params["PaliGemma"]["llm"]}
        if not collect_hidden:
            outs, _ = self.llm.apply(llm_params, *args)
            return tg.split_outputs(layout, _JOINT, outs), None
        (outs, _), variables = self.llm.apply(llm_params, *args, mutable=["intermediates"])
        inter = variables["intermediates"]["layers"]
        per_layer = inter["hidden"][0]  # per expert: [L, B, T_e, D_e]
        return tg.split_outputs(layout, _JOINT, outs), {
            "hidden": tg.split_outputs(layout, _JOINT, per_layer, axis=1),
            "attn_probs": inter["attn"]["attn_probs"][0],
        }

    def velocity_from_hidden(self, params, n2_hidden):
        return pi05.linear(params["action_out_proj_2"], n2_hidden)

    def forward(self, params, obs: Observation, x_t, time, *, collect_hidden=False) -> dict:
        """One joint pass -> {"v_t": [B, H, A] (the AE's), "hidden": {group: [B, n, D]}, "intermediates":
        None or (collect_hidden) per-layer hidden states and attention probabilities, see `transformer`}."""
        self.check_observation(obs)
        prefix_tokens, obs_valid = self.embed_prefix(params, obs)
        step_tokens, conds = self.embed_step(params, x_t, time)
        final, inter = self.transformer(params, prefix_tokens, step_tokens, obs_valid, conds, collect_hidden=collect_hidden)
        return {"v_t": self.velocity_from_hidden(params, final["N2"]), "hidden": final, "intermediates": inter}

    def prefill(self, params, obs: Observation) -> dict:
        """The prefix pass: OBS + SQ through the VLM into the KV cache. -> context for `denoise_velocity`."""
        self.check_observation(obs)
        layout = tg.make_layout(self.groups, self.lengths)
        prefix_tokens, obs_valid = self.embed_prefix(params, obs)
        pos, mask = tg.positions(layout, obs_valid), tg.attention_mask(layout, obs_valid)
        pre, step = layout.stage_span("prefix"), layout.stage_span("step")
        prefix_in = tg.tokens_per_expert(layout, "prefix", prefix_tokens, NUM_EXPERTS)
        _, kv_cache = self.llm.apply({"params": params["PaliGemma"]["llm"]}, prefix_in, pos[:, pre], mask[:, pre, pre])
        return {"kv_cache": kv_cache, "positions": pos[:, step], "mask": mask[:, step, :]}

    def denoise_velocity(self, params, context: dict, x_t, t):
        """One Euler step's AE velocity [B, H, A]: one joint pass of N1, MQ, AQ, N2 through PE and AE
        reading the cache."""
        layout = tg.make_layout(self.groups, self.lengths)
        step_tokens, conds = self.embed_step(params, x_t, jnp.broadcast_to(t, (x_t.shape[0],)))
        step_in = tg.tokens_per_expert(layout, "step", step_tokens, NUM_EXPERTS)
        conds = [None if e is None else cond for e, cond in zip(step_in, conds, strict=True)]
        outs, _ = self.llm.apply(
            {"params": params["PaliGemma"]["llm"]},
            step_in,
            context["positions"],
            context["mask"],
            conds,
            kv_cache=context["kv_cache"],
        )
        return self.velocity_from_hidden(params, tg.split_outputs(layout, "step", outs)["N2"])
