"""Local LeRobot datasets (format v3.0) through the `lerobot` package; never downloads.

A dataset is found by `root` (a folder holding meta/info.json) or by repo id in the local LeRobot cache
($HF_LEROBOT_HOME, default ~/.cache/huggingface/lerobot, then <repo_id>). Anything missing is an error
naming where we looked. v2.1 datasets (what openpi reads) must be converted first:

    python -m lerobot.datasets.v30.convert_dataset_v21_to_v30 --repo-id=<id> --root=<v2.1 dir> --push-to-hub=false

Action chunks of H steps follow LeRobot's delta timestamps (0, 1/fps, ..., (H-1)/fps): past an episode's
end the last frame is repeated and those steps are flagged in "action_is_pad".
"""

from __future__ import annotations

import dataclasses
import json
import os
import pathlib
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import pyarrow as pa

from priorvla_jax.data.errors import DataKeyError, DatasetNotFoundError

SUPPORTED_VERSION = "v3.0"
CONVERT_HINT = (
    "python -m lerobot.datasets.v30.convert_dataset_v21_to_v30 --repo-id=<id> --root=<v2.1 dir> --push-to-hub=false"
)


def _forbid_downloads() -> None:
    """lerobot silently downloads whatever is missing; we run offline by contract."""
    os.environ["HF_HUB_OFFLINE"] = "1"
    try:
        import huggingface_hub.constants as hf_constants

        hf_constants.HF_HUB_OFFLINE = True
    except ImportError:  # pragma: no cover - lerobot depends on huggingface_hub
        pass


@dataclasses.dataclass(frozen=True)
class DatasetSpec:
    """Which dataset and which of its episodes.

    Attributes:
      repo_id: LeRobot repo id, resolved in the local cache when `root` is not given.
      root: local dataset folder (holds meta/info.json).
      tasks: keep only episodes whose task is one of these (e.g. one LIBERO suite out of a merged
        dataset); None keeps all.
      num_episodes: seeded subset of N of the eligible episodes (few-shot 10 / standard 50 / large 250);
        None keeps all eligible episodes.
      episodes_per_task: seeded subset of N episodes of each task instead (few-shot per task on a
        multi-task set: 5 demos of each held-out task); an episode's task is its `tasks` list. Not with
        num_episodes.
      episode_seed: seed of that subset.
      video_backend: LeRobot's video decoder ("torchcodec", "pyav"); None = LeRobot's default.
    """

    repo_id: str | None = None
    root: str | None = None
    tasks: tuple[str, ...] | None = None
    num_episodes: int | None = None
    episode_seed: int = 0
    video_backend: str | None = None
    episodes_per_task: int | None = None

    def __post_init__(self):
        if self.num_episodes is not None and self.episodes_per_task is not None:
            raise ValueError(f"give num_episodes ({self.num_episodes}) or episodes_per_task "
                             f"({self.episodes_per_task}), not both")
        for name in ("num_episodes", "episodes_per_task"):
            n = getattr(self, name)
            if n is not None and n < 1:
                raise ValueError(f"{name} must be positive, got {n}")


def lerobot_home() -> pathlib.Path:
    default = pathlib.Path(os.environ.get("HF_HOME", "~/.cache/huggingface")).expanduser() / "lerobot"
    return pathlib.Path(os.environ.get("HF_LEROBOT_HOME", default)).expanduser()


def resolve_root(spec: DatasetSpec) -> pathlib.Path:
    """The dataset folder; DatasetNotFoundError if it has no meta/info.json, ValueError if not v3.0."""
    if spec.root:
        root, how = pathlib.Path(spec.root).expanduser(), "config root"
    elif spec.repo_id:
        root, how = lerobot_home() / spec.repo_id, f"repo id {spec.repo_id!r} in the local LeRobot cache ($HF_LEROBOT_HOME)"
    else:
        raise ValueError("dataset spec needs `root` (a local LeRobot dataset folder) or `repo_id`")
    info_path = root / "meta" / "info.json"
    if not info_path.is_file():
        raise DatasetNotFoundError(
            f"no LeRobot dataset at {root} (looked for {info_path}, from {how}). Datasets are never downloaded "
            f"at run time: fetch it first (e.g. `huggingface-cli download --repo-type dataset <repo_id> "
            f"--local-dir {root}`), or set the config's dataset root."
        )
    version = json.loads(info_path.read_text()).get("codebase_version")
    if version != SUPPORTED_VERSION:
        raise ValueError(
            f"{info_path}: LeRobot format {version!r}, expected {SUPPORTED_VERSION!r}. Convert it with: {CONVERT_HINT}"
        )
    return root


@dataclasses.dataclass(frozen=True)
class EpisodeSelection:
    """The episodes a run trains on (recorded with the run)."""

    dataset_root: str
    episodes: tuple[int, ...]
    tasks: tuple[str, ...] | None
    num_episodes: int | None
    episode_seed: int
    episodes_per_task: int | None = None

    def save(self, path: str | os.PathLike) -> pathlib.Path:
        path = pathlib.Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(dataclasses.asdict(self), indent=2))
        return path


def select_episodes(
    episode_tasks: Mapping[int, Sequence[str]], spec: DatasetSpec, *, root: str = ""
) -> EpisodeSelection:
    """Task filter, then a seeded subset of `num_episodes`, or of `episodes_per_task` of each task (sorted).
    episode_tasks: {episode index: tasks}."""
    eligible = sorted(
        i for i, tasks in episode_tasks.items() if spec.tasks is None or any(t in spec.tasks for t in tasks)
    )
    if spec.tasks is not None and not eligible:
        known = sorted({t for tasks in episode_tasks.values() for t in tasks})
        raise DataKeyError(f"task filter {list(spec.tasks)} matches no episode in {root}; tasks there: {known}")
    chosen = eligible
    if spec.num_episodes is not None:
        if spec.num_episodes > len(eligible):
            raise ValueError(
                f"asked for {spec.num_episodes} episodes but only {len(eligible)} match the task filter in {root}"
            )
        rng = np.random.default_rng(spec.episode_seed)
        chosen = sorted(rng.choice(np.asarray(eligible), size=spec.num_episodes, replace=False).tolist())
    if spec.episodes_per_task is not None:
        by_task: dict[tuple[str, ...], list[int]] = {}
        for i in eligible:
            by_task.setdefault(tuple(episode_tasks[i]), []).append(i)
        short = {" / ".join(t): len(ix) for t, ix in by_task.items() if len(ix) < spec.episodes_per_task}
        if short:
            raise ValueError(f"asked for {spec.episodes_per_task} episodes of each task but {root} holds fewer of "
                             f"these tasks (task: episodes): {short}")
        rng = np.random.default_rng(spec.episode_seed)
        chosen = sorted(int(i) for t in sorted(by_task)
                        for i in rng.choice(np.asarray(by_task[t]), size=spec.episodes_per_task, replace=False))
    return EpisodeSelection(root, tuple(int(i) for i in chosen), spec.tasks, spec.num_episodes, spec.episode_seed,
                            spec.episodes_per_task)


class LeRobotSource:
    """Random access to (transformable) samples of a local LeRobot v3.0 dataset.

    `sample(i)` -> {feature key: numpy array (images CHW float32 in [0, 1]), "<action_key>" [H, d],
    "action_is_pad" [H] bool, "task": str, ...} for the i-th frame of the selected episodes.

    Action chunks follow LeRobot's delta-timestamp query exactly (offsets 0..H-1 frames, clamped to the
    episode, pad flags where clamped; the tests compare with LeRobot's own query), but are cut from the
    numeric column in memory: LeRobot's query reads the H rows through the image-decoding row path, which
    decodes H extra frames of every camera per sample.
    """

    def __init__(self, spec: DatasetSpec, *, action_horizon: int, action_key: str) -> None:
        _forbid_downloads()
        import torch
        from lerobot.datasets.lerobot_dataset import LeRobotDataset, LeRobotDatasetMetadata

        # LeRobot converts every frame with small torch ops; torch's default intra-op thread pool makes each
        # ~10x slower here (threads fight over the cores). Parallelism comes from the loader's workers.
        torch.set_num_threads(1)

        self.spec = spec
        self.root = resolve_root(spec)
        self.action_key = action_key
        self.action_horizon = action_horizon
        meta = LeRobotDatasetMetadata(spec.repo_id or self.root.name, root=self.root)
        if action_key not in meta.features:
            raise DataKeyError(
                f"{self.root}: dataset has no feature {action_key!r} for actions; features: {sorted(meta.features)}"
            )
        episode_tasks = dict(zip(meta.episodes["episode_index"], meta.episodes["tasks"]))
        self.selection = select_episodes(episode_tasks, spec, root=str(self.root))
        self._check_files(meta, range(meta.total_episodes))
        # All episodes are opened and we select frames ourselves: LeRobot's `episodes=` argument builds a
        # Python index map by reading every row (decoding every image) at start-up.
        self.dataset = LeRobotDataset(spec.repo_id or self.root.name, root=self.root, video_backend=spec.video_backend)
        bounds = {
            int(e): (int(a), int(b))
            for e, a, b in zip(meta.episodes["episode_index"], meta.episodes["dataset_from_index"], meta.episodes["dataset_to_index"])
        }
        self.frames = np.concatenate(
            [np.arange(*bounds[e], dtype=np.int64) for e in self.selection.episodes] or [np.zeros(0, np.int64)]
        )
        # [N] position of each selected frame within its episode (0 = the episode's first frame).
        self.frame_in_episode = np.concatenate(
            [np.arange(bounds[e][1] - bounds[e][0], dtype=np.int64) for e in self.selection.episodes]
            or [np.zeros(0, np.int64)]
        )
        self._table_columns: dict[str, np.ndarray] = {}
        self._actions = self._column(action_key)
        self._chunk_rows, self._chunk_is_pad = chunk_indices(self._column("episode_index").reshape(-1), action_horizon)
        self.camera_keys = tuple(meta.camera_keys)

    def _check_files(self, meta, episodes) -> None:
        """LeRobot would download missing data/video files; we raise instead."""
        for ep in episodes:
            paths = [self.root / meta.get_data_file_path(ep)]
            paths += [self.root / meta.get_video_file_path(ep, k) for k in meta.video_keys]
            for p in paths:
                if not p.is_file():
                    raise DatasetNotFoundError(f"{self.root}: episode {ep} needs {p}, which does not exist")

    def _column(self, key: str) -> np.ndarray:
        """A whole numeric column of the table: [N_all] or [N_all, d] (cached)."""
        if key not in self._table_columns:
            table = self.dataset.hf_dataset.data
            if key not in table.column_names:
                raise DataKeyError(f"{self.root}: no column {key!r}; columns: {table.column_names}")
            col = table.column(key).combine_chunks()
            if pa.types.is_list(col.type) or pa.types.is_fixed_size_list(col.type):
                arr = col.flatten().to_numpy(zero_copy_only=False).reshape(len(col), -1)
            else:
                arr = col.to_numpy(zero_copy_only=False)
            self._table_columns[key] = arr
        return self._table_columns[key]

    def __len__(self) -> int:
        return int(self.frames.shape[0])

    def sample(self, index: int) -> dict[str, Any]:
        row = int(self.frames[int(index)])
        item = self.dataset[row]
        out: dict[str, Any] = {}
        for key, value in item.items():
            out[key] = value.numpy() if hasattr(value, "numpy") else value
        out[self.action_key] = self._actions[self._chunk_rows[row]]
        out["action_is_pad"] = self._chunk_is_pad[row].copy()
        return out

    def numeric_rows(self, keys: Sequence[str], frames: np.ndarray) -> dict[str, np.ndarray]:
        """Values of numeric `keys` at the given selected-frame positions, without decoding images; the
        action key gives its chunks [n, H, d]."""
        rows = self.frames[frames]
        return {
            key: self._actions[self._chunk_rows[rows]] if key == self.action_key else self._column(key)[rows]
            for key in keys
        }


def chunk_indices(episode_index: np.ndarray, horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """For the rows of a table sorted by episode: [N, H] row index of each chunk step and [N, H] pad flags,
    as LeRobot's delta-timestamp query computes them (clamped into the episode; pad where clamped)."""
    n = episode_index.shape[0]
    starts = np.zeros(n, dtype=np.int64)
    ends = np.zeros(n, dtype=np.int64)
    boundaries = np.flatnonzero(np.diff(episode_index)) + 1
    for s, e in zip(np.concatenate([[0], boundaries]), np.concatenate([boundaries, [n]])):
        starts[s:e], ends[s:e] = s, e
    wanted = np.arange(n)[:, None] + np.arange(horizon)[None, :]
    is_pad = (wanted >= ends[:, None]) | (wanted < starts[:, None])
    return np.clip(wanted, starts[:, None], ends[:, None] - 1), is_pad
