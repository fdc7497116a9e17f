"""Closed-loop evaluation of a served policy in a simulated benchmark, over openpi's websocket protocol.

One core for every benchmark of `sim/benchmarks.py`: simulated ALOHA (TransferCube / Insertion, the
default) and Meta-World (`benchmark="metaworld"`). Any server speaking the protocol works (ours, openpi's):
the client connects, reads the metadata frame, then per query sends the benchmark's request (an `aloha` or
`metaworld` one, from the benchmark's env) and gets `{"actions": [H, action_dim], ...}` back. It executes
the first `execute_steps` (k) actions of each chunk, then queries again, or, with `temporal_ensemble` m
(ACT's temporal ensembling), executes per step the weighted mean of what every chunk still covering that
step predicted for it, the i-th oldest weighted exp(-m i).

The evaluation settings (benchmark, k, ensembling, episode cap, image size, cameras) the user passes come
first; the unset ones are the policy's own (the "evaluation" of its made.json, which the server sends in its
metadata), then the benchmark's defaults. A folder being resumed keeps its recorded settings.

Episodes are (task, mode, seed): every seed of `seeds` runs in every scene mode (easy; hard with the `eval`
appearance pool) for every task. `num_envs` of them run at once (rollout.run_episodes: each env in a worker
process, the policy asked one request at a time); every query carries a noise_seed derived from its
episode, so an episode's record is the same one at a time or N at once, resumed or not. The output folder holds
  episodes.jsonl      one line per finished episode, appended as it finishes (the run is resumable: finished
                      (task, mode, seed) episodes are not rerun)
  settings.json       the settings that define the episodes; a rerun with other settings is refused
  results.json        per episode, per task x mode (and per difficulty group x mode where the benchmark has
                      groups): n, successes, rate, 95% Wilson score interval
  success_rates.png   bar plot of the rates with the Wilson intervals as error bars
  videos/             optional rollout videos (mp4, needs `imageio-ffmpeg`)

This module runs episodes; `episode_log` keeps the resume log, `stats` the Wilson intervals and the
per-cell summary, `media` the plot and the videos.
"""

from __future__ import annotations

from collections.abc import Callable
import dataclasses
import functools
import json
import pathlib
from typing import Any, Literal

import numpy as np

from priorvla_jax.errors import SettingError, UserError
from priorvla_jax.sim import appearance, benchmarks, rollout
from priorvla_jax.sim.episode import check_seed
from priorvla_jax.sim.episode_log import (
    append_record,
    bound_settings,
    check_policy,
    check_settings,
    load_records,
    record_settings,
)
from priorvla_jax.sim.media import plot_success_rates, video_support, write_video
from priorvla_jax.sim.rollout import EpisodeProgress, EpisodeSpec, episode_name
from priorvla_jax.sim.stats import summarize, summarize_groups

MODES = ("easy", "hard")
RESULTS_FILE = "results.json"
PLOT_FILE = "success_rates.png"
# The settings a policy may recommend (made.json's "evaluation"); unset fields of EvalConfig take them.
POLICY_SETTINGS = ("execute_steps", "temporal_ensemble", "max_steps", "height", "width", "cameras")


class ServerUnreachableError(UserError, ConnectionError):
    """No policy server accepted the connection within connect_timeout."""


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """Closed-loop evaluation of a served policy on a simulated benchmark.

    Attributes:
        benchmark: "aloha" or "metaworld"; None: the policy's (its made.json / server metadata), else "aloha".
        host: the policy server's host (default 127.0.0.1) or, with port None, a full ws:// URI.
        port: the policy server's port.
        api_key: sent as `Authorization: Api-Key ...` when set.
        out_dir: where results, the resume log, the plot and videos go.
        tasks: the benchmark's task names (ALOHA: transfer_cube, insertion, transfer_cube_mirrored; Meta-World:
            its 50, without "-v3"); None: the policy's (the tasks it was trained on, from its made.json or the
            server's metadata; a resumed folder's own), else the shipped base's.
        modes: any of "easy", "hard"; Hard draws from `hard_pool` (the held-out "eval" pool by default).
        seeds: episode seeds, run in every task x mode.
        execute_steps: k, actions executed from each returned chunk before querying again; None: the policy's.
        temporal_ensemble: ACT's temporal ensembling weight m (ACT: 0.01 with k = 1): each executed action is
            the mean of the overlapping chunks' predictions for that step, the i-th oldest weighted
            exp(-m i); None: the policy's (which may be none: each chunk's own first k actions).
        max_steps: episode cap; None: the policy's, else the benchmark's (ALOHA 400, Meta-World 200).
        height: image height of every camera sent to the policy; None: the policy's.
        width: image width of every camera sent to the policy; None: the policy's.
        cameras: which cameras to send (ALOHA: cam_high, cam_left_wrist, cam_right_wrist; Meta-World: corner,
            gripper, ...); None: the policy's.
        hard_pool: appearance pool of Hard ("eval": held out from the train-pool demos).
        prompt: task prompt; None = the task's default.
        save_videos: write one mp4 per episode (of `video_camera`); needs imageio-ffmpeg.
        video_camera: the camera recorded in the videos (sent to the policy or not); None: the benchmark's.
        video_size: (height, width) the videos are rendered at, apart from the policy's images (None: theirs).
        connect_timeout: seconds to wait for the server to accept connections.
        checkpoint: evaluate the policy at this folder (params/ and assets/: an export or a training step
            folder) in this process instead of a server; host and port are then unused.
        policy_config: the config the checkpoint was trained with (with `checkpoint`); None: the
            benchmark's base config.
        num_denoise_steps: Euler steps of the flow-matching sampler (with `checkpoint`; the server's default).
        num_envs: episodes run at once, each env in a worker process of its own (1: one at a time in this
            process): the envs step and render while the policy answers the others' queries, one at a time,
            so the records do not depend on it (with noise "episode"). On 2 cores one at a time is as fast
            (docs/training.md, "Evaluation"); more pays where the cores outnumber what the policy uses.
        noise: "episode": every request carries a noise_seed derived from its episode and query index, so an
            episode's outcome is a function of the policy, the settings and (task, mode, seed) alone;
            "server": the policy draws the noise (openpi's servers ignore noise_seed; folders evaluated before
            noise seeds). None: a resumed folder's, else "episode".
    """

    benchmark: str | None = None
    host: str = "127.0.0.1"
    port: int | None = 8000
    api_key: str | None = None
    out_dir: str = "eval_results"
    tasks: tuple[str, ...] | None = None
    modes: tuple[str, ...] = MODES
    seeds: tuple[int, ...] = tuple(range(10_000, 10_050))
    execute_steps: int | None = None
    temporal_ensemble: float | None = None
    max_steps: int | None = None
    height: int | None = None
    width: int | None = None
    cameras: tuple[str, ...] | None = None
    hard_pool: appearance.Pool = "eval"
    prompt: str | None = None
    save_videos: bool = False
    video_camera: str | None = None
    video_size: tuple[int, int] | None = (240, 320)
    connect_timeout: float = 300.0
    checkpoint: str | None = None
    policy_config: str | None = None
    num_denoise_steps: int = 10
    num_envs: int = 1
    noise: Literal["episode", "server"] | None = None

    def __post_init__(self):
        if self.benchmark is not None and self.benchmark not in benchmarks.NAMES:
            raise SettingError(f"EvalConfig.benchmark must be one of {benchmarks.NAMES}, got {self.benchmark!r}")
        bad_modes = [m for m in self.modes if m not in MODES]
        if not self.modes or bad_modes or len(set(self.modes)) != len(self.modes):
            raise SettingError(f"EvalConfig.modes must be distinct names from {MODES}, got {self.modes}")
        if not self.seeds or len(set(self.seeds)) != len(self.seeds):
            raise SettingError(f"EvalConfig.seeds must be a non-empty list of distinct seeds, got {self.seeds}")
        for s in self.seeds:
            check_seed(s)
        if self.num_envs < 1:
            raise SettingError(f"EvalConfig.num_envs must be positive, got {self.num_envs}")
        if self.noise not in (None, "episode", "server"):
            raise SettingError(f"EvalConfig.noise must be 'episode' or 'server', got {self.noise!r}")
        if self.execute_steps is not None and self.execute_steps < 1:
            raise SettingError(f"EvalConfig.execute_steps must be positive, got {self.execute_steps}")
        if self.temporal_ensemble is not None and not (np.isfinite(self.temporal_ensemble) and self.temporal_ensemble >= 0):
            raise SettingError(f"EvalConfig.temporal_ensemble must be None or a finite m >= 0, got {self.temporal_ensemble}")
        if self.checkpoint is not None and not (pathlib.Path(self.checkpoint) / "params").is_dir():
            raise FileNotFoundError(f"EvalConfig.checkpoint: no params/ in {self.checkpoint} (expected an export of "
                                    "scripts/pretrain_*_base.py or a training checkpoint's step folder)")
        if self.benchmark is not None:
            bench = self.bench
            if bench.make_env is None:
                raise SettingError(f"{bench.name} is evaluated by its own protocol: python {bench.client}")
            bad_tasks = [t for t in self.tasks or () if t not in bench.tasks]
            if self.tasks is not None and (not self.tasks or bad_tasks or len(set(self.tasks)) != len(self.tasks)):
                raise SettingError(f"EvalConfig.tasks must be distinct {bench.name} tasks from {bench.tasks}, got {self.tasks}")
            if self.video_camera is not None and self.video_camera not in bench.cameras:
                raise SettingError(f"EvalConfig.video_camera {self.video_camera!r} is not a {bench.name} camera: "
                                 f"{list(bench.cameras)}")
            bad_cams = [c for c in self.cameras or () if c not in bench.cameras]
            if self.cameras is not None and (bad_cams or len(set(self.cameras)) != len(self.cameras)):
                raise SettingError(f"EvalConfig.cameras must be distinct {bench.name} cameras from {bench.cameras}, "
                                 f"got {self.cameras}")
        if self.resolved_fields_set:
            if self.save_videos and self.video_size is None and self.video_camera not in self.cameras:
                raise SettingError(f"EvalConfig.video_camera {self.video_camera!r} is not among the cameras "
                                 f"{self.cameras} (set video_size to render it apart)")
            self.env(self.tasks[0], "easy").close()  # validates cameras, image size, max_steps, pool

    @property
    def bench(self) -> benchmarks.Benchmark:
        return benchmarks.get(self.benchmark or "aloha")

    @property
    def resolved_fields_set(self) -> bool:
        return (self.benchmark is not None and self.tasks is not None and self.video_camera is not None
                and self.policy_config is not None and self.noise is not None and all(
                    getattr(self, f) is not None for f in POLICY_SETTINGS if f != "temporal_ensemble"))

    def resolved(self, policy_settings: dict | None = None) -> EvalConfig:
        """Every unset field filled: the policy's recommended settings first, then the benchmark's defaults."""
        policy_settings = dict(policy_settings or {})
        benchmark = self.benchmark or policy_settings.get("benchmark") or "aloha"
        bench = benchmarks.get(benchmark)
        if policy_settings.get("benchmark", benchmark) != benchmark:
            policy_settings = {}  # another benchmark's settings say nothing about this one
        fill = {}
        for f in POLICY_SETTINGS:
            if getattr(self, f) is None:
                value = policy_settings.get(f, bench.defaults[f]) if f != "temporal_ensemble" else policy_settings.get(f)
                fill[f] = tuple(value) if f == "cameras" else value
        tasks = self.tasks or tuple(policy_settings.get("tasks") or ()) or bench.base_tasks
        return dataclasses.replace(
            self, benchmark=benchmark, tasks=tasks, noise=self.noise or "episode",
            video_camera=self.video_camera or bench.video_camera,
            policy_config=self.policy_config or policy_settings.get("policy_config") or bench.policy_config, **fill)

    def env(self, task: str, mode: str):
        """The benchmark's env for one (task, mode) of this evaluation (resolved settings)."""
        return self.bench.make_env(task, mode, self.hard_pool, self.cameras, self.height, self.width, self.max_steps,
                                   self.prompt)

    def settings(self) -> dict[str, Any]:
        """What defines an episode's outcome (besides the policy); must match on resume (resolved settings)."""
        if not self.resolved_fields_set:
            raise SettingError("EvalConfig.settings() needs resolved settings: call resolved() first")
        ensemble = {} if self.temporal_ensemble is None else {"temporal_ensemble": self.temporal_ensemble}
        if self.checkpoint is not None:  # the policy too, when it is known: a rerun may not mix two
            ensemble["checkpoint"] = str(pathlib.Path(self.checkpoint).resolve())
            ensemble["policy_config"], ensemble["num_denoise_steps"] = self.policy_config, self.num_denoise_steps
        # ALOHA folders written before there were benchmarks have no "benchmark" key; they still resume.
        bench = {} if self.benchmark == "aloha" else {"benchmark": self.benchmark}
        # Folders evaluated before noise seeds have no "noise" key: the server drew the noise.
        noise = {} if self.noise == "server" else {"noise": self.noise}
        return {**bench, **noise, "execute_steps": self.execute_steps, **ensemble, "max_steps": self.max_steps,
                "height": self.height, "width": self.width, "cameras": list(self.cameras), "hard_pool": self.hard_pool,
                "prompt": self.prompt}

    def episodes(self) -> list[tuple[str, str, int]]:
        return [(t, m, int(s)) for t in self.tasks for m in self.modes for s in self.seeds]


# --- the whole evaluation ---
def write_results(config: EvalConfig, records: dict, out_dir: pathlib.Path, metadata: Any = None) -> dict:
    bench = config.bench
    episodes = [records[key] for key in config.episodes() if key in records]
    summary = summarize(episodes, config.tasks, config.modes, bench.max_reward)
    results = {"settings": config.settings(), "seeds": list(config.seeds), "server_metadata": metadata,
               "summary": summary, "episodes": episodes}
    if bench.group is not None:
        results["groups"] = summarize_groups(episodes, config.modes, bench.group)
    tmp = out_dir / (RESULTS_FILE + ".tmp")
    tmp.write_text(json.dumps(results, indent=1, default=str))
    tmp.replace(out_dir / RESULTS_FILE)
    if summary:
        plot_success_rates(summary, out_dir / PLOT_FILE)
    return results


def recorded_metadata(out_dir: pathlib.Path) -> Any:
    """The server metadata in out_dir's results.json (None without one): a rerun's provenance."""
    path = out_dir / RESULTS_FILE
    return json.loads(path.read_text()).get("server_metadata") if path.is_file() else None


def connect(host: str, port: int | None, api_key: str | None, timeout: float, log: Callable[[str], None] = print):
    """A client of the policy server at host:port, waiting up to `timeout` s for it to accept (saying so);
    ServerUnreachableError when none does."""
    from priorvla_jax.serving.client import WebsocketClient

    where = host if port is None else f"{host}:{port}"
    log(f"connecting to the policy server at {where} (waiting up to {timeout:.0f} s for it to start)")
    try:
        return WebsocketClient(host, port, api_key=api_key, connect_timeout=timeout)
    except (ConnectionRefusedError, OSError) as err:
        raise ServerUnreachableError(
            f"no policy server at {where} after {timeout:.0f} s ({err}): start one (python serve_policy.py --config "
            f"... --checkpoint ... --port {port}), or evaluate a checkpoint in this process with --checkpoint") from err


def _connect(config: EvalConfig, log: Callable[[str], None] = print):
    return connect(config.host, config.port, config.api_key, config.connect_timeout, log)


def policy_identity(metadata: Any) -> dict | None:
    """The policy's identity in a server's metadata ("policy_id": config, checkpoint, dtype, digest of its
    weights; serving/policy.py), None when the server does not say (e.g. openpi's)."""
    identity = metadata.get("policy_id") if isinstance(metadata, dict) else None
    return dict(identity) if isinstance(identity, dict) else None


def policy_settings(metadata: Any) -> dict:
    """The evaluation settings a policy recommends: its metadata's "evaluation" (made.json's), else none."""
    settings = metadata.get("evaluation") if isinstance(metadata, dict) else None
    return dict(settings) if isinstance(settings, dict) else {}


def checkpoint_settings(config: EvalConfig) -> dict:
    """An in-process checkpoint's config (the user's, else its made.json's, else the benchmark's base config)
    and the evaluation settings its made.json (or its base's) recommends."""
    from priorvla_jax.serving.policy import evaluation_settings

    made = pathlib.Path(config.checkpoint) / "made.json"
    own = json.loads(made.read_text()) if made.is_file() else {}
    name = config.policy_config or own.get("config") or benchmarks.get(config.benchmark or "aloha").policy_config
    return {"policy_config": name, **evaluation_settings(name, config.checkpoint)}


def env_for(config: EvalConfig, key: tuple[str, str]):
    """The env of one (task, mode) of an evaluation (module-level: env worker processes unpickle it)."""
    return config.env(*key)


def evaluate(
    config: EvalConfig, log: Callable[[str], None] = print, *, infer: Callable[[dict], dict] | None = None,
    metadata: Any = None, progress: bool = False,
) -> dict:
    """Runs every episode not yet in `out_dir`, then writes results.json and the plot. Returns the results.

    infer: query a policy in this process (e.g. `Policy.infer`, with its `metadata`) instead of the server
    at `host`/`port`; the requests and replies are the same dicts the websocket carries. Without it,
    `config.checkpoint` (if set) is loaded as such a policy.

    Unset settings are resolved (EvalConfig.resolved) from the folder's recorded settings when it is being
    resumed, else from the policy: `metadata`, the checkpoint's made.json, or the server's metadata frame.
    With nothing left to run, no policy is asked for its metadata: results.json keeps the one recorded
    by the run that ran the episodes (unless `metadata` is given). Episodes of another policy than the
    folder's (its identity in the metadata: serving/policy.py) are refused. progress: a bar of the episodes
    done and their successes so far.
    """
    out_dir = pathlib.Path(config.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    client = None
    recorded = bound_settings(out_dir)
    if recorded is not None:  # a folder being resumed: its own settings, unless the user's differ (refused below)
        config = dataclasses.replace(config, noise=config.noise or recorded.get("noise", "server"))
        config = config.resolved({"benchmark": "aloha", **recorded})
    elif metadata is not None or infer is not None:
        config = config.resolved(policy_settings(metadata))
    elif config.checkpoint is not None:
        config = config.resolved(checkpoint_settings(config))
    else:
        client = _connect(config, log)
        metadata = client.get_server_metadata()
        config = config.resolved(policy_settings(metadata))
    try:
        config = dataclasses.replace(config)  # re-validate with every setting known
        check_settings(out_dir, config.settings())
        records = load_records(out_dir)
        pending = [key for key in config.episodes() if key not in records]
        video_camera = config.video_camera if config.save_videos else None
        if video_camera is not None and (why := video_support()) is not None:
            log(f"warning: {why}; no videos will be written")
            video_camera = None
        log(f"{config.bench.name}: {len(config.episodes()) - len(pending)} episodes already done, {len(pending)} to run "
            f"(k = {config.execute_steps}, ensemble {config.temporal_ensemble}, {config.height}x{config.width}, "
            f"cameras {list(config.cameras)}, cap {config.max_steps}, {config.num_envs} at once)")
        if not pending and metadata is None:
            metadata = recorded_metadata(out_dir)
        if pending and infer is None and client is None and config.checkpoint is not None:
            from priorvla_jax.serving.policy import Policy

            policy = Policy.from_checkpoint(config.policy_config, config.checkpoint, param_dtype="float32",
                                            num_steps=config.num_denoise_steps)
            infer, metadata = policy.infer, {**policy.metadata, "checkpoint": config.settings()["checkpoint"]}
        if pending and infer is None and client is None:
            client = _connect(config, log)
            metadata = client.get_server_metadata()
        if pending:
            identity = policy_identity(metadata)
            check_policy(out_dir, identity)
            specs = [EpisodeSpec(key=(t, m, s), env_key=(t, m), task=t, mode=m, seed=s) for t, m, s in pending]
            run_logged(
                specs, functools.partial(env_for, config), infer or client.infer, out_dir, records, bench=config.bench,
                num_envs=config.num_envs, video_camera=video_camera, video_size=config.video_size,
                video_name=lambda spec: f"{spec.task}_{spec.mode}_seed{spec.seed}.mp4",
                on_first=lambda: record_settings(out_dir, config.settings(), tasks=config.tasks, identity=identity),
                describe=lambda spec, r: (f"{episode_name(spec.task, spec.mode, spec.seed)}: success={r['success']} "
                                          f"steps={r['steps']} max_reward={r['max_reward']}"),
                log=log, progress=progress, k=config.execute_steps, temporal_ensemble=config.temporal_ensemble,
                noise_seeds=config.noise == "episode")
    finally:
        if client is not None:
            client.close()
    return write_results(config, records, out_dir, metadata)


def run_logged(specs: list[EpisodeSpec], make_env: Callable[[Any], Any], infer: Callable[[dict], dict],
               out_dir: pathlib.Path, records: dict, *, bench: benchmarks.Benchmark, num_envs: int, video_camera: str | None,
               video_size: tuple[int, int] | None, video_name: Callable[[EpisodeSpec], str],
               on_first: Callable[[], None], describe: Callable[[EpisodeSpec, dict], str],
               log: Callable[[str], None], progress: bool, **episode_kwargs) -> None:
    """Runs the pending episodes (rollout.run_episodes, num_envs at once), each logged to out_dir's
    episodes.jsonl as it ends (with its video under videos/), so a stopped run resumes after the last one;
    on_first() when the first ends (the settings bind the folder only once it holds an episode). A
    record is the episode's own plus its spec's extra fields. Any benchmark's evaluation runs through it."""
    bar = EpisodeProgress(len(specs), f"{bench.name} episodes", progress)

    def done(spec: EpisodeSpec, record: dict, frames: list) -> None:
        record = {**record, **spec.extra}
        if video_camera is not None:
            write_video(out_dir / "videos" / video_name(spec), frames, bench.fps)
        if bar.finished == 0:
            on_first()
        append_record(out_dir, record)
        records[spec.key] = record
        bar.done(record, last=f"{spec.task}/{spec.mode}")
        log(describe(spec, record))

    try:
        rollout.run_episodes(specs, make_env, infer, num_envs, done, video_camera=video_camera,
                             video_size=video_size, action_dim=bench.action_dim, **episode_kwargs)
    finally:
        bar.close()
