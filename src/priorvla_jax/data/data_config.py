"""Data configuration: dataset, policy, transforms, norm stats and tokenizer in one frozen dataclass."""

from __future__ import annotations

import dataclasses
import logging
import pathlib
from typing import Any, Literal

from priorvla_jax.data.errors import DataKeyError
from priorvla_jax.errors import closest_names
from priorvla_jax.data.lerobot_source import DatasetSpec
from priorvla_jax.data.normalize import (
    NormMode,
    NormStats,
    check_norm_stats,
    load_norm_stats,
    norm_stats_path,
)
from priorvla_jax.data import policy_base
from priorvla_jax.data.policy_base import PolicySpec, RequestPath
from priorvla_jax.data.tokenizer import DEFAULT_MAX_TOKEN_LEN, PromptTokenizer
from priorvla_jax.data.transforms import PipelineConfig

logger = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class TaskData:
    """One task of a benchmark that trains a model per task (RoboTwin 2.0): its dataset and its prompt."""

    name: str
    repo_id: str  # the task's LeRobot dataset (resolved in the local LeRobot cache)
    prompt: str  # for episodes and requests without one


@dataclasses.dataclass(frozen=True)
class DataConfig:
    """Everything needed to turn a LeRobot dataset into model batches (and requests into model inputs).

    Attributes:
      dataset: which local dataset and episodes.
      policy: module name under `policies/` ("libero", "aloha", "droid").
      policy_options: keyword arguments of that module's make_policy (e.g. (("adapt_to_pi", False),)).
      repack: (request path, dataset key) pairs; None = the policy's default for its usual dataset layout.
      action_horizon: H, steps per action chunk.
      model_action_dim: the model's padded state/action width (32).
      asset_id: folder under `assets_dir` with norm_stats.json; None = the policy's default.
      assets_dir: where compute_norm_stats writes and training reads `<asset_id>/norm_stats.json`.
      base_checkpoint_dir: if set, reuse the stats shipped in `<base_checkpoint_dir>/assets/<asset_id>/` (a
        frozen Prior Expert expects the normalisation it was trained with) instead of `assets_dir`.
      norm_mode: "quantile" (pi0.5's default) or "zscore".
      tokenizer_path: SentencePiece model; None = $PRIORVLA_PALIGEMMA_TOKENIZER, then openpi's cache.
      max_token_len: L.
      discrete_state_input: pi0.5's prompt with the discretised state (off in openpi's LIBERO pi0.5 recipe).
      default_prompt: used when a sample/request has no prompt (overrides the policy's default).
      image_size: (height, width) after resize-with-pad.
      task_choices: for benchmarks that train one model per task, the tasks this config can train on
        (name -> dataset and prompt); `task` picks one (required for training when there are choices). The
        task's dataset fills `dataset.repo_id` unless the dataset names its own root or repo id, its prompt
        is the default prompt unless one is set, and its norm stats live in `<assets_dir>/<task>/`.
      task: the task to train on: the name of one of `task_choices`.
    """

    dataset: DatasetSpec = DatasetSpec()
    policy: str = "libero"
    policy_options: tuple[tuple[str, Any], ...] = ()
    repack: tuple[tuple[RequestPath, str], ...] | None = None
    action_horizon: int = 50
    model_action_dim: int = 32
    asset_id: str | None = None
    assets_dir: str = "assets"
    base_checkpoint_dir: str | None = None
    norm_mode: NormMode = "quantile"
    tokenizer_path: str | None = None
    max_token_len: int = DEFAULT_MAX_TOKEN_LEN
    discrete_state_input: bool = True
    default_prompt: str | None = None
    image_size: tuple[int, int] = (224, 224)
    task_choices: tuple[TaskData, ...] = ()
    task: str | None = None

    def selected_task(self, *, required: bool = True) -> TaskData | None:
        """The chosen task (None without choices). A missing (when required) or unknown choice is an error
        listing the tasks."""
        names = [t.name for t in self.task_choices]
        if not names:
            if self.task is not None:
                raise DataKeyError(f"data.task={self.task!r}, but this config has no per-task selection")
            return None
        if self.task is None:
            if not required:
                return None
            raise DataKeyError(f"this config trains one model per task: pick one with --data.task NAME; tasks: {names}")
        for t in self.task_choices:
            if t.name == self.task:
                return t
        close = closest_names(self.task, names, n=3, cutoff=0.5)
        raise DataKeyError(f"unknown task {self.task!r} (closest: {close}); tasks of this config's dataset: {names}")

    def resolved_dataset(self) -> DatasetSpec:
        """The dataset to read: the chosen task's unless the dataset spec names its own."""
        task = self.selected_task()
        if task is None or self.dataset.root or self.dataset.repo_id:
            return self.dataset
        return dataclasses.replace(self.dataset, repo_id=task.repo_id)

    def resolved_default_prompt(self) -> str | None:
        task = self.selected_task(required=False)
        return self.default_prompt if self.default_prompt is not None or task is None else task.prompt

    def resolved_assets_dir(self) -> pathlib.Path:
        """Where compute_norm_stats writes and training reads the stats: per task when there are choices."""
        task = self.selected_task()
        return pathlib.Path(self.assets_dir) / task.name if task is not None else pathlib.Path(self.assets_dir)

    def make_policy(self) -> PolicySpec:
        """The embodiment `policy` names, from the registry the `policies/` package fills."""
        return policy_base.make_policy(self.policy, **dict(self.policy_options))

    def resolved_repack(self) -> tuple[tuple[RequestPath, str], ...]:
        return self.repack if self.repack is not None else self.make_policy().repack

    def action_key(self) -> str:
        """The dataset feature that becomes the request's "actions"."""
        for path, source in self.resolved_repack():
            if path == ("actions",):
                return source
        raise KeyError("repack maps no dataset key to request key 'actions'; training needs one")

    def resolved_asset_id(self) -> str:
        return self.asset_id if self.asset_id is not None else self.make_policy().asset_id

    def norm_stats_file(self) -> pathlib.Path:
        base = pathlib.Path(self.base_checkpoint_dir) / "assets" if self.base_checkpoint_dir else self.resolved_assets_dir()
        return norm_stats_path(base, self.resolved_asset_id())

    def load_norm_stats(self, *, check: bool = True) -> dict[str, NormStats]:
        """Reads the stats and (by default) checks them against the policy's dims; errors stop here."""
        stats = load_norm_stats(self.norm_stats_file())
        if check:
            policy = self.make_policy()
            check_norm_stats(
                stats, {"state": policy.state_dim, "actions": policy.action_dim}, self.norm_mode
            ).raise_if_errors()
        return stats

    def make_tokenizer(self) -> PromptTokenizer:
        return PromptTokenizer.from_config(self.tokenizer_path, self.max_token_len, self.discrete_state_input)

    def pipeline_config(self, norm_stats: dict[str, NormStats] | None = None) -> PipelineConfig:
        return PipelineConfig(
            policy=self.make_policy(),
            norm_stats=norm_stats if norm_stats is not None else self.load_norm_stats(),
            tokenizer=self.make_tokenizer(),
            norm_mode=self.norm_mode,
            model_action_dim=self.model_action_dim,
            image_size=self.image_size,
            default_prompt=self.resolved_default_prompt(),
        )


WorkerType = Literal["thread", "process"]


@dataclasses.dataclass(frozen=True)
class LoaderConfig:
    """Batching. A batch is a pure function of (seed, step); per-host slices of the global batch.

    Attributes:
      global_batch_size: examples per step over all hosts.
      seed: shuffling (and augmentation) seed.
      num_workers: 0 = build batches in the calling thread; N = N threads/processes, each building whole
        batches, `prefetch` steps ahead.
      worker_type: "thread" (cheap start, shares the dataset) or "process" (no GIL; each opens the dataset).
      prefetch: batches kept in flight.
      host_index / host_count: this host's slice [host_index * B/host_count, (host_index + 1) * B/host_count)
        (the trainer sets both from JAX's process index and count).
      augment: apply the training-only image augmentation (JAX) to each batch.
      augment_geometric: with `augment`, also crop (95%) and rotate (+-5 deg) the non-wrist cameras; off, only
        the colour jitter runs. Off for fixed simulated cameras where the object spans a few pixels: the crop
        shifts it by up to 5% of the image, which is a large part of its placement range.
      early_frames / early_frame_repeat: the first `early_frames` frames of every episode appear
        `early_frame_repeat` times in each epoch (1 = uniform). Where every episode starts from the same joint
        state, only the images tell the early frames apart; later the state shows where the arm is heading,
        and uniform sampling lets a policy learn to follow the state instead of looking (docs/aloha.md).
    """

    global_batch_size: int = 32
    seed: int = 42
    num_workers: int = 0
    worker_type: WorkerType = "thread"
    prefetch: int = 2
    host_index: int = 0  # this host's index (the trainer sets it from JAX's process index)
    host_count: int = 1  # hosts the global batch is split over (the trainer sets it from JAX's process count)
    augment: bool = False
    augment_geometric: bool = True
    early_frames: int = 0  # frames at the start of each episode that are oversampled (0 = none)
    early_frame_repeat: int = 1  # times each of those frames appears per epoch

    def __post_init__(self) -> None:
        if self.early_frames < 0 or self.early_frame_repeat < 1:
            raise ValueError(
                f"LoaderConfig: early_frames must be >= 0 and early_frame_repeat >= 1, "
                f"got {self.early_frames} and {self.early_frame_repeat}"
            )
