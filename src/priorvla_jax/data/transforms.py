"""Composable sample transforms in openpi's order (docs/data.md, "Transforms").

Inputs:  repack -> policy inputs -> delta actions -> normalise -> default prompt -> resize images ->
         tokenise (with the normalised state at its native dimension) -> pad state/actions to action_dim.
Outputs: unnormalise -> absolute actions -> policy outputs (cuts the padding, embodiment conversions).

Every transform is a small frozen dataclass mapping a sample dict to a new sample dict (inputs are never
mutated). A sample after the input transforms is:

    {"images": {cam: [224, 224, 3] uint8}, "image_masks": {cam: bool}, "state": [action_dim] float32,
     "tokenized_prompt": [L] int32, "tokenized_prompt_mask": [L] bool, "prompt": str,
     "actions": [H, action_dim] float32 and "action_is_pad": [H] bool (training only)}
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from priorvla_jax.data import image_tools
from priorvla_jax.data.errors import DataKeyError, DataShapeError
from priorvla_jax.data.normalize import NormMode, NormStats, normalize, unnormalize
from priorvla_jax.data.policy_base import PolicySpec, RequestPath
from priorvla_jax.data.tokenizer import PromptTokenizer

Sample = dict[str, Any]
Transform = Callable[[Mapping[str, Any]], Sample]


def compose(transforms: Sequence[Transform]) -> Transform:
    """Applies transforms left to right."""

    def run(sample: Mapping[str, Any]) -> Sample:
        out = dict(sample)
        for t in transforms:
            out = t(out)
        return out

    return run


# ---------------------------------------------------------------------------------------------- inputs


@dataclasses.dataclass(frozen=True)
class Repack:
    """Dataset sample (flat LeRobot keys) -> request dict (nested request paths).

    Keys the dataset adds beside features ("action_is_pad") are carried through. `optional` dataset keys
    (the prompt source) may be absent.
    """

    pairs: tuple[tuple[RequestPath, str], ...]
    passthrough: tuple[str, ...] = ("action_is_pad",)
    optional: tuple[str, ...] = ("task", "prompt")

    def __call__(self, sample: Mapping[str, Any]) -> Sample:
        out: Sample = {}
        for path, source in self.pairs:
            if source not in sample:
                if source in self.optional:
                    continue
                raise DataKeyError(
                    f"repack: dataset sample has no key {source!r} (for request key {'/'.join(path)!r}); "
                    f"available keys: {sorted(sample)}"
                )
            node = out
            for key in path[:-1]:
                node = node.setdefault(key, {})
            node[path[-1]] = sample[source]
        for key in self.passthrough:
            if key in sample:
                out[key] = sample[key]
        return out


@dataclasses.dataclass(frozen=True)
class PolicyInputs:
    policy: PolicySpec

    def __call__(self, sample: Mapping[str, Any]) -> Sample:
        out = self.policy.inputs(sample)
        if "action_is_pad" in sample:
            out["action_is_pad"] = np.asarray(sample["action_is_pad"], dtype=bool)
        return out


def delta_actions(state: np.ndarray, actions: np.ndarray, mask: Sequence[bool]) -> np.ndarray:
    """actions[..., H, d] minus state[..., d] on the dims where mask is True (first len(mask) dims)."""
    m = np.asarray(mask, dtype=bool)
    d = m.shape[-1]
    out = np.array(actions, dtype=np.float32, copy=True)
    out[..., :d] -= np.expand_dims(np.where(m, state[..., :d], 0.0), axis=-2)
    return out


def absolute_actions(state: np.ndarray, actions: np.ndarray, mask: Sequence[bool]) -> np.ndarray:
    """Inverse of `delta_actions`."""
    m = np.asarray(mask, dtype=bool)
    d = m.shape[-1]
    out = np.array(actions, dtype=np.float32, copy=True)
    out[..., :d] += np.expand_dims(np.where(m, state[..., :d], 0.0), axis=-2)
    return out


@dataclasses.dataclass(frozen=True)
class DeltaActions:
    mask: tuple[bool, ...] | None

    def __call__(self, sample: Mapping[str, Any]) -> Sample:
        if self.mask is None or "actions" not in sample:
            return dict(sample)
        return {**sample, "actions": delta_actions(sample["state"], sample["actions"], self.mask)}


@dataclasses.dataclass(frozen=True)
class Normalize:
    """Normalises "state" and (if present) "actions" with their stats; keys without stats are an error."""

    stats: Mapping[str, NormStats]
    mode: NormMode = "quantile"

    def __call__(self, sample: Mapping[str, Any]) -> Sample:
        out = dict(sample)
        for key in ("state", "actions"):
            if key in sample:
                if key not in self.stats:
                    raise DataKeyError(f"normalise: norm stats have no entry {key!r}; have {sorted(self.stats)}")
                out[key] = normalize(sample[key], self.stats[key], self.mode, key=key)
        return out


@dataclasses.dataclass(frozen=True)
class DefaultPrompt:
    prompt: str | None

    def __call__(self, sample: Mapping[str, Any]) -> Sample:
        if sample.get("prompt") is None and self.prompt is not None:
            return {**sample, "prompt": self.prompt}
        return dict(sample)


@dataclasses.dataclass(frozen=True)
class ResizeImages:
    height: int = 224
    width: int = 224

    def __call__(self, sample: Mapping[str, Any]) -> Sample:
        images = {k: image_tools.resize_with_pad(v, self.height, self.width) for k, v in sample["images"].items()}
        return {**sample, "images": images}


@dataclasses.dataclass(frozen=True)
class TokenizePrompt:
    """Adds tokenized_prompt / tokenized_prompt_mask; the state must still be at its native dimension."""

    tokenizer: PromptTokenizer

    def __call__(self, sample: Mapping[str, Any]) -> Sample:
        prompt = sample.get("prompt")
        if prompt is None:
            raise DataKeyError(
                "tokenise: the sample has no 'prompt' and the config has no default_prompt; send a prompt "
                "or set default_prompt"
            )
        state = sample["state"] if self.tokenizer.discrete_state_input else None
        tokens, mask = self.tokenizer.tokenize(prompt, state)
        return {**sample, "tokenized_prompt": tokens, "tokenized_prompt_mask": mask}


def pad_to_dim(x: np.ndarray, dim: int, *, key: str) -> np.ndarray:
    """Zero-pads the last axis to `dim`; a longer last axis is an error (the model cannot take it)."""
    if x.shape[-1] > dim:
        raise DataShapeError(f"pad: {key!r} has dimension {x.shape[-1]} > model action_dim {dim}")
    if x.shape[-1] == dim:
        return np.asarray(x, dtype=np.float32)
    pad = [(0, 0)] * (x.ndim - 1) + [(0, dim - x.shape[-1])]
    return np.pad(np.asarray(x, dtype=np.float32), pad)


@dataclasses.dataclass(frozen=True)
class PadStatesAndActions:
    action_dim: int = 32

    def __call__(self, sample: Mapping[str, Any]) -> Sample:
        out = {**sample, "state": pad_to_dim(sample["state"], self.action_dim, key="state")}
        if "actions" in sample:
            out["actions"] = pad_to_dim(sample["actions"], self.action_dim, key="actions")
        return out


# ---------------------------------------------------------------------------------------------- outputs


@dataclasses.dataclass(frozen=True)
class Unnormalize:
    stats: Mapping[str, NormStats]
    mode: NormMode = "quantile"

    def __call__(self, sample: Mapping[str, Any]) -> Sample:
        out = dict(sample)
        for key in ("state", "actions"):
            if key in sample and key in self.stats:
                out[key] = unnormalize(sample[key], self.stats[key], self.mode, key=key)
        return out


@dataclasses.dataclass(frozen=True)
class AbsoluteActions:
    mask: tuple[bool, ...] | None

    def __call__(self, sample: Mapping[str, Any]) -> Sample:
        if self.mask is None:
            return dict(sample)
        return {**sample, "actions": absolute_actions(sample["state"], sample["actions"], self.mask)}


@dataclasses.dataclass(frozen=True)
class PolicyOutputs:
    policy: PolicySpec

    def __call__(self, sample: Mapping[str, Any]) -> Sample:
        return self.policy.outputs(sample)


# ---------------------------------------------------------------------------------------------- pipelines


@dataclasses.dataclass(frozen=True)
class PipelineConfig:
    """What the transforms need; built from the data config by the loader / server.

    Attributes:
      policy: the embodiment (policies.<name>.make_policy()).
      norm_stats: {"state": NormStats, "actions": NormStats}.
      tokenizer: prompt tokenizer (PaliGemma or the tiny model).
      norm_mode: "quantile" (pi0.5) or "zscore".
      model_action_dim: width the model pads state and actions to (32).
      image_size: (height, width) the images are resized (with padding) to.
      default_prompt: used when neither request nor dataset has a prompt (overrides the policy's default).
    """

    policy: PolicySpec
    norm_stats: Mapping[str, NormStats]
    tokenizer: PromptTokenizer
    norm_mode: NormMode = "quantile"
    model_action_dim: int = 32
    image_size: tuple[int, int] = (224, 224)
    default_prompt: str | None = None


def input_transforms(cfg: PipelineConfig, *, repack: tuple[tuple[RequestPath, str], ...] | None) -> list[Transform]:
    """The input chain; `repack=None` for requests that already use the policy's request keys (serving)."""
    chain: list[Transform] = []
    if repack is not None:
        chain.append(Repack(repack))
    chain += [
        PolicyInputs(cfg.policy),
        DeltaActions(cfg.policy.delta_mask),
        Normalize(cfg.norm_stats, cfg.norm_mode),
        DefaultPrompt(cfg.default_prompt if cfg.default_prompt is not None else cfg.policy.default_prompt),
        ResizeImages(*cfg.image_size),
        TokenizePrompt(cfg.tokenizer),
        PadStatesAndActions(cfg.model_action_dim),
    ]
    return chain


def output_transforms(cfg: PipelineConfig) -> list[Transform]:
    """Model output {"actions": [H, 32], "state": [32] (the normalised input state)} -> robot actions."""
    return [
        Unnormalize(cfg.norm_stats, cfg.norm_mode),
        AbsoluteActions(cfg.policy.delta_mask),
        PolicyOutputs(cfg.policy),
    ]


def stats_transforms(policy: PolicySpec) -> Callable[[Mapping[str, Any]], tuple[np.ndarray, np.ndarray | None]]:
    """Vectorised repacked-request -> (state, actions) after policy inputs and delta actions (what norm stats
    are computed over; docs/data.md, "Norm stats")."""

    def run(request: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray | None]:
        state, actions = policy.state_and_actions(request)
        if actions is not None and policy.delta_mask is not None:
            actions = delta_actions(state, actions, policy.delta_mask)
        return state, actions

    return run
