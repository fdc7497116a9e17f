"""A trained policy behind one call: request dict in, robot actions out (what `serve_policy.py` serves).

    policy = Policy.from_checkpoint("priorvla_tiny", "checkpoints/priorvla_tiny/run/199")
    out = policy.infer({"state": ..., "images": {"cam_high": ...}})   # {"actions": [H, A], "policy_timing": ...}

Pipeline per request: validation (`serving/requests.py`: a map, finite numbers, numeric dtypes) -> the config's policy input
transforms (docs/data.md, "Transforms") -> the jitted sampler (compiled and warmed up at construction) -> the output
transforms -> a finiteness check (a non-finite result is an error, never a reply).

Checkpoint directory: `<dir>/params/` (Orbax `{"params": tree}`, openpi's layout; `from_checkpoint` loads it in
bfloat16 by default, serve_policy.py in the checkpoint's own dtype), `<dir>/assets/<asset_id>/norm_stats.json`
(asset_id: the config's, else the policy's default) and an optional `made.json` (training/made.py: its
evaluation settings go into the metadata frame).

Randomness: each request's initial noise is `requests.noise_for_seed(seed)`, a pure function of one integer. The
seed is the request's optional `noise_seed` field when given, else the next draw of the policy's own seeded
generator. So a reply for a request with `noise_seed` is reproduced exactly by `Policy.infer` on the same
request, whatever else the server was doing (batch composition does not change the noise).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import dataclasses
import functools
import logging
import pathlib
import threading
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from priorvla_jax.data import image_tools
from priorvla_jax.data.errors import InvalidDataError, NormStatsError
from priorvla_jax.data.normalize import NormStats, check_norm_stats, load_norm_stats, norm_stats_path
from priorvla_jax.data.transforms import compose, input_transforms, output_transforms
from priorvla_jax.models import params_io, pi05, tree_paths
from priorvla_jax.models.observation import Observation, example_observation
from priorvla_jax.serving.requests import (
    NOISE_SEED_KEY,
    NonFiniteActionsError,
    RequestError,
    noise_for_seed,
    parse_noise_seed,
    validate_request,
)

logger = logging.getLogger(__name__)

@dataclasses.dataclass
class Prepared:
    """One request after the input transforms, ready to be batched."""

    sample: dict[str, Any]  # images (uint8 HWC), image_masks, state [D], tokenized_prompt, ..._mask
    noise: np.ndarray  # [H, action_dim] float32
    seed: int
    input_ms: float


@functools.lru_cache(maxsize=8)
def _compiled_sampler(model_spec, num_steps: int):
    """(model, jitted sampler) per (model config, num_steps), shared by every Policy of the process."""
    from priorvla_jax.models import specs
    model = specs.build_model(model_spec)

    def sample(params, obs, noise):
        return model.sample_actions(params, None, obs, num_steps=num_steps, noise=noise)

    return model, jax.jit(sample)


def evaluation_settings(config_name: str, checkpoint_dir: str | pathlib.Path) -> dict:
    """The closed-loop settings a checkpoint's made.json recommends ("evaluation": benchmark, tasks, actions
    executed per query, ensembling, image size, cameras, episode cap; training/made.py), from the checkpoint
    folder's made.json or, for a step folder saved before runs wrote one, the base's of its config; {} when
    neither has any."""
    from priorvla_jax.training import made
    from priorvla_jax.training.config import get_config

    return made.evaluation_settings(checkpoint_dir, get_config(config_name).data.base_checkpoint_dir)


def params_digest(params) -> str:
    """A digest of a parameter tree as served (every array's path, dtype, shape and bytes): the identity of
    the policy's weights, sent in the metadata so that an evaluation folder can refuse to mix two policies."""
    import hashlib

    h = hashlib.blake2b(digest_size=16)
    for path, value in sorted(tree_paths.flatten(params).items()):
        arr = np.ascontiguousarray(np.asarray(value))
        h.update(f"{path}|{arr.dtype.str}|{arr.shape}|".encode())
        h.update(arr.view(np.uint8).reshape(-1).data if arr.size else b"")
    return h.hexdigest()


class Policy:
    """Config + parameters + norm stats -> `infer(request)`. Thread-safe; batches with `infer_batch`.

    Args:
      train_config: a `TrainConfig` (from `priorvla_jax.training.config.get_config`).
      params: the model's parameter tree (numpy or jax arrays; cast to `param_dtype`).
      norm_stats: {"state": NormStats, "actions": NormStats}, checked against the policy's dims.
      num_steps: Euler steps of the sampler (static: one compiled program per batch size).
      param_dtype: "bfloat16" (default), "float32" or None (as stored).
      default_prompt: overrides the config's default prompt for requests without one.
      seed: seeds the generator that draws a noise seed for requests without `noise_seed`.
      batch_sizes: batch sizes to compile (micro-batches are padded up to the next one). (1,) by default.
      warmup: compile and run every batch size once now, so the first request is not slow.
      evaluation: closed-loop settings the policy recommends (made.json's "evaluation"), sent in the
        metadata frame so that evaluation clients need no flags.
    """

    def __init__(
        self,
        train_config,
        params,
        norm_stats: Mapping[str, NormStats],
        *,
        num_steps: int = 10,
        param_dtype: str | None = "bfloat16",
        default_prompt: str | None = None,
        seed: int = 0,
        batch_sizes: Sequence[int] = (1,),
        warmup: bool = True,
        evaluation: Mapping[str, Any] | None = None,
    ) -> None:
        if num_steps < 1:
            raise ValueError(f"num_steps must be >= 1, got {num_steps}")
        self.train_config = train_config
        self.config_name: str = train_config.name
        data = train_config.data
        self.policy_spec = data.make_policy()
        check_norm_stats(
            norm_stats, {"state": self.policy_spec.state_dim, "actions": self.policy_spec.action_dim}, data.norm_mode
        ).raise_if_errors()
        self.norm_stats = dict(norm_stats)
        pipeline = data.pipeline_config(self.norm_stats)
        if default_prompt is not None:
            pipeline = dataclasses.replace(pipeline, default_prompt=default_prompt)
        self.default_prompt = (
            pipeline.default_prompt if pipeline.default_prompt is not None else self.policy_spec.default_prompt
        )
        self._inputs = compose(input_transforms(pipeline, repack=None))
        self._outputs = compose(output_transforms(pipeline))
        self.num_steps = int(num_steps)
        self.evaluation = dict(evaluation) if evaluation else None
        self.model, self._sample = _compiled_sampler(train_config.model, self.num_steps)
        self.base_config = base = train_config.base
        self.model_action_dim = base.action_dim
        self.action_horizon = base.action_horizon
        self.image_resolution = tuple(base.image_resolution)
        self.camera_keys = tuple(base.camera_keys)
        self.max_token_len = base.max_token_len
        self.param_dtype = param_dtype
        dtype = {"bfloat16": jnp.bfloat16, "float32": jnp.float32, None: None}[param_dtype]
        params_io.compare_trees(
            {p: tuple(np.shape(v)) for p, v in tree_paths.flatten(params).items()},
            {p: tuple(v.shape) for p, v in tree_paths.flatten(self.model.param_shapes()).items()},
            f"parameters for config {self.config_name!r}",
        )
        served = pi05.cast_floating(params, dtype)
        self.params_digest = params_digest(served)
        self.checkpoint: str | None = None  # the folder it was loaded from (from_checkpoint)
        self.params = jax.device_put(served)
        self.batch_sizes = tuple(sorted(set(int(b) for b in batch_sizes)))
        if not self.batch_sizes or self.batch_sizes[0] < 1:
            raise ValueError(f"batch_sizes must be positive integers, got {batch_sizes}")
        self._seed_rng = np.random.default_rng(seed)
        self._seed_lock = threading.Lock()
        if warmup:
            self.warmup()

    # ------------------------------------------------------------------------------------------ building

    @classmethod
    def from_checkpoint(cls, config_name: str, checkpoint_dir: str | pathlib.Path, **kwargs) -> Policy:
        """Loads `<checkpoint_dir>/params` and `<checkpoint_dir>/assets/<asset_id>/norm_stats.json`."""
        from priorvla_jax.training.config import get_config

        train_config = get_config(config_name)
        checkpoint_dir = pathlib.Path(checkpoint_dir).expanduser()
        if not checkpoint_dir.is_dir():
            raise FileNotFoundError(f"checkpoint directory not found: {checkpoint_dir}")
        model, _ = _compiled_sampler(train_config.model, int(kwargs.get("num_steps", 10)))
        dtype = kwargs.get("param_dtype", "bfloat16")
        params = params_io.restore_params(
            checkpoint_dir / "params",
            expected=model.param_shapes(),
            dtype={"bfloat16": jnp.bfloat16, "float32": np.float32, None: None}[dtype],
        )
        stats_file = norm_stats_path(checkpoint_dir / "assets", train_config.data.resolved_asset_id())
        if not stats_file.is_file():
            raise NormStatsError(
                f"norm stats not found at {stats_file}: a checkpoint directory must hold "
                f"assets/{train_config.data.resolved_asset_id()}/norm_stats.json next to params/"
            )
        kwargs.setdefault("evaluation", evaluation_settings(config_name, checkpoint_dir))
        policy = cls(train_config, params, load_norm_stats(stats_file), **kwargs)
        policy.checkpoint = str(checkpoint_dir.resolve())
        return policy

    @property
    def action_dim(self) -> int:
        """The robot's action dimension (what `actions` in a reply has)."""
        return self.policy_spec.action_dim

    @property
    def metadata(self) -> dict[str, Any]:
        """The server's first frame: config name, horizon, action dim and the policy's metadata."""
        return {
            "config_name": self.config_name,
            "policy": self.policy_spec.name,
            "action_horizon": int(self.action_horizon),
            "action_dim": int(self.action_dim),
            "state_dim": int(self.policy_spec.state_dim),
            "default_prompt": self.default_prompt,
            "num_steps": self.num_steps,
            **{k: list(v) if isinstance(v, tuple) else v for k, v in self.policy_spec.metadata},
            **({"evaluation": self.evaluation} if self.evaluation else {}),
            "policy_id": self.identity,
        }

    @property
    def identity(self) -> dict[str, Any]:
        """What makes this policy this one: config, checkpoint folder, served dtype, sampler steps and the
        digest of its weights as served (an evaluation folder pins it: sim/evaluate.py)."""
        return {"config_name": self.config_name, "checkpoint": self.checkpoint, "param_dtype": self.param_dtype,
                "num_steps": self.num_steps, "params_digest": self.params_digest}

    def warmup(self) -> None:
        """Compiles and runs the sampler once per batch size."""
        for b in self.batch_sizes:
            start = time.perf_counter()
            obs = example_observation(self.base_config, b, with_state=True)
            noise = np.zeros((b, self.action_horizon, self.model_action_dim), np.float32)
            jax.block_until_ready(self._sample(self.params, obs, noise))
            logger.info("compiled and warmed up batch size %d in %.1f s", b, time.perf_counter() - start)

    # ------------------------------------------------------------------------------------------ inference

    def next_seed(self) -> int:
        with self._seed_lock:
            return int(self._seed_rng.integers(0, 2**63))

    def prepare(self, request: Any) -> Prepared:
        """Validates and transforms one request. Raises RequestError (naming the problem) on bad input."""
        start = time.perf_counter()
        validate_request(request)
        request = dict(request)
        seed = parse_noise_seed(request.pop(NOISE_SEED_KEY)) if NOISE_SEED_KEY in request else self.next_seed()
        try:
            sample = self._inputs(request)
        except RequestError:
            raise
        except InvalidDataError as err:  # the transforms' validation, naming the key: the client's to fix
            raise RequestError(str(err) or type(err).__name__) from err
        self._check_sample(sample)
        noise = noise_for_seed(seed, self.action_horizon, self.model_action_dim)
        return Prepared(sample, noise, seed, (time.perf_counter() - start) * 1e3)

    def _check_sample(self, sample: Mapping[str, Any]) -> None:
        """One observation per request: reject batched inputs that slipped through the policy module."""
        h, w = self.image_resolution
        state = np.asarray(sample["state"])
        if state.shape != (self.model_action_dim,):
            raise RequestError(
                f"the state must be one vector of {self.policy_spec.state_dim} values (one observation per "
                f"request); after the policy transforms it has shape {state.shape}"
            )
        for cam in self.camera_keys:
            img = np.asarray(sample["images"][cam])
            if img.shape != (h, w, 3):
                raise RequestError(f"camera {cam!r}: expected one image, got shape {img.shape} after resizing")

    def _batch_observation(self, items: Sequence[Prepared], size: int) -> tuple[Observation, np.ndarray]:
        """Stacks prepared requests, padding to `size` by repeating the first (padding rows are dropped)."""
        rows = list(items) + [items[0]] * (size - len(items))
        s = [p.sample for p in rows]
        obs = Observation(
            images={c: image_tools.uint8_to_unit_range(np.stack([x["images"][c] for x in s])) for c in self.camera_keys},
            image_masks={c: np.asarray([bool(x["image_masks"][c]) for x in s]) for c in self.camera_keys},
            tokenized_prompt=np.stack([x["tokenized_prompt"] for x in s]).astype(np.int32),
            tokenized_prompt_mask=np.stack([x["tokenized_prompt_mask"] for x in s]).astype(bool),
            state=np.stack([x["state"] for x in s]).astype(np.float32),
        )
        return obs, np.stack([p.noise for p in rows])

    def bucket(self, n: int) -> int:
        """The compiled batch size that n requests run at."""
        for b in self.batch_sizes:
            if b >= n:
                return b
        raise ValueError(f"{n} requests exceed the largest compiled batch size {self.batch_sizes[-1]}")

    def run_batch(self, items: Sequence[Prepared]) -> list[dict | Exception]:
        """Runs prepared requests as one model call; per request the reply dict or the exception."""
        start = time.perf_counter()
        obs, noise = self._batch_observation(items, self.bucket(len(items)))
        actions = np.asarray(jax.block_until_ready(self._sample(self.params, obs, noise)))
        infer_ms = (time.perf_counter() - start) * 1e3
        results: list[dict | Exception] = []
        for i, item in enumerate(items):
            try:
                results.append(self._finish(item, actions[i], infer_ms, len(items)))
            except Exception as err:  # noqa: BLE001  (reported per request)
                results.append(err)
        return results

    def _finish(self, item: Prepared, model_actions: np.ndarray, infer_ms: float, batch: int) -> dict:
        start = time.perf_counter()
        if not np.all(np.isfinite(model_actions)):
            raise NonFiniteActionsError(
                f"the model produced non-finite actions (NaN/inf in {int(np.sum(~np.isfinite(model_actions)))} of "
                f"{model_actions.size} values, noise_seed {item.seed}); refusing to send them"
            )
        out = self._outputs({"actions": model_actions, "state": item.sample["state"]})
        actions = np.ascontiguousarray(out["actions"], dtype=np.float32)
        if not np.all(np.isfinite(actions)):
            raise NonFiniteActionsError(
                f"the output transforms produced non-finite actions (noise_seed {item.seed}); refusing to send them"
            )
        timing = {
            "infer_ms": infer_ms,
            "input_ms": item.input_ms,
            "output_ms": (time.perf_counter() - start) * 1e3,
            "batch_size": batch,
        }
        return {"actions": actions, "policy_timing": timing}

    def infer(self, request: Mapping[str, Any]) -> dict:
        """One request -> {"actions": [H, action_dim] float32, "policy_timing": {...}} (raises on errors)."""
        result = self.run_batch([self.prepare(request)])[0]
        if isinstance(result, Exception):
            raise result
        return result

    def infer_batch(self, requests: Sequence[Mapping[str, Any]]) -> list[dict]:
        """Several requests in one model call (at most the largest compiled batch size)."""
        results = self.run_batch([self.prepare(r) for r in requests])
        for r in results:
            if isinstance(r, Exception):
                raise r
        return results
