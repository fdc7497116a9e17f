"""Closed-loop LIBERO / LIBERO-PRO evaluation of a served policy, by openpi's LIBERO protocol.

Any server that speaks openpi's websocket protocol works (ours with a `libero` config, openpi's own
`serve_policy.py --env LIBERO`): per task of the suite and per trial (the task's benchmark initial state
0, 1, ...), the env resets, settles for 10 dummy steps, and the client sends `libero` requests (env.py:
both images rotated 180 degrees and resized with padding to 224, state [8], the task's language), executes
the first `replan_steps` (openpi: 5) actions of each returned chunk and asks again, until LIBERO's success
check or the suite's step cap (220 / 280 / 300 / 520 / 400 for spatial / object / goal / 10 / 90).

The output folder holds, as the other benchmarks' (sim/evaluate.py, whose episode loop runs here too):
  episodes.jsonl      one line per finished episode (task name, task_id, suite, trial, success, steps,
                      queries; the log's generic key names the suite `mode` and the trial `seed` too);
                      resumable: a rerun skips the finished (task, trial) episodes
  settings.json       what defines an episode; a rerun with other settings is refused
  results.json        per task and for the whole suite: n, successes, rate, 95% Wilson interval
  success_rates.png   the rates with their Wilson intervals (tasks by index, the suite last)
  videos/             optional agentview videos, one mp4 per episode
"""

from __future__ import annotations

from collections.abc import Callable
import dataclasses
import json
import pathlib
from typing import Any

from priorvla_jax.errors import SettingError
from priorvla_jax.sim import evaluate as sim_evaluate
from priorvla_jax.sim import rollout
from priorvla_jax.sim.episode_log import check_policy, check_settings, load_records, record_settings
from priorvla_jax.sim.libero import suites
from priorvla_jax.sim.libero.benchmark import BENCHMARK
from priorvla_jax.sim.media import plot_success_rates, video_support
from priorvla_jax.sim.stats import summarize, summarize_groups

RESULTS_FILE = sim_evaluate.RESULTS_FILE
PLOT_FILE = sim_evaluate.PLOT_FILE


@dataclasses.dataclass(frozen=True)
class LiberoEvalConfig:
    """A LIBERO / LIBERO-PRO evaluation of a served policy.

    Attributes:
        suite: a LIBERO suite (libero_spatial, libero_object, libero_goal, libero_10, libero_90) or a
            LIBERO-PRO variant of one of the four (`<suite>_lan`, `_object`, `_swap`, `_task`).
        tasks: task indices in the suite (LIBERO's order); None: every task.
        num_trials: episodes per task: the task's benchmark initial states 0 .. num_trials - 1 (at most 50;
            openpi and the paper: 50).
        host: the policy server's host, or with port None a full ws:// URI.
        port: the policy server's port.
        api_key: sent as `Authorization: Api-Key ...` when set.
        out_dir: results, the resume log, the plot and the videos.
        save_videos: one agentview mp4 per episode (needs imageio-ffmpeg).
        replan_steps: actions executed from each chunk before asking again (openpi: 5).
        resolution: LIBERO's camera render size (openpi: 256).
        image_size: the requests' image size (openpi: 224).
        antialias: LIBERO's multisampled rendering (False: about half the CPU cost a camera, pixels differ
            slightly from the training data's; for CPU smoke runs).
        num_steps_wait: settle steps after each reset (openpi: 10).
        max_steps: episode cap in policy steps; None: the suite's (openpi's caps).
        seed: LIBERO's sampler seed, set before every reset (openpi: 7).
        prompt: replaces every task's language in the requests (None: the task's).
        video_size: (height, width) of the videos.
        connect_timeout: seconds to wait for the server to accept connections.
    """

    suite: str = "libero_spatial"
    tasks: tuple[int, ...] | None = None
    num_trials: int = 50
    host: str = "127.0.0.1"
    port: int | None = 8000
    api_key: str | None = None
    out_dir: str = "eval/libero"
    save_videos: bool = False
    replan_steps: int = 5
    resolution: int = 256
    image_size: int = 224
    antialias: bool = True
    num_steps_wait: int = 10
    max_steps: int | None = None
    seed: int = 7
    prompt: str | None = None
    video_size: tuple[int, int] = (256, 256)
    connect_timeout: float = 300.0

    def __post_init__(self):
        suites.check_suite(self.suite)
        if not 1 <= self.num_trials <= 50:
            raise SettingError(f"LiberoEvalConfig.num_trials must be in 1..50 (each task's initial states), got "
                             f"{self.num_trials}")
        if self.replan_steps < 1:
            raise SettingError(f"LiberoEvalConfig.replan_steps must be positive, got {self.replan_steps}")
        if self.tasks is not None:
            n = suites.num_tasks(self.suite)
            if not self.tasks or len(set(self.tasks)) != len(self.tasks) or not all(0 <= t < n for t in self.tasks):
                raise SettingError(f"LiberoEvalConfig.tasks must be distinct task indices in 0..{n - 1} of "
                                 f"{self.suite}, got {self.tasks}")
        self.env_config(0)  # validates the env settings

    @property
    def task_ids(self) -> tuple[int, ...]:
        return self.tasks if self.tasks is not None else tuple(range(suites.num_tasks(self.suite)))

    def env_config(self, task_id: int):
        from priorvla_jax.sim.libero import env as env_lib

        return env_lib.LiberoConfig(suite=self.suite, task_id=task_id, resolution=self.resolution,
                                    image_size=self.image_size, antialias=self.antialias,
                                    num_steps_wait=self.num_steps_wait, max_steps=self.max_steps, seed=self.seed,
                                    prompt=self.prompt)

    def settings(self) -> dict[str, Any]:
        """What defines an episode's outcome besides the policy; must match on resume."""
        # A _lan / _task variant's prompts are its BDDL's instruction (suites.task_prompt); folders evaluated
        # before that sent the base task's and must not be resumed with the new ones.
        source = {"prompts": "bddl"} if suites.variant(self.suite) in suites.PROMPT_FROM_BDDL else {}
        return {"benchmark": "libero", "suite": self.suite, "replan_steps": self.replan_steps,
                "resolution": self.resolution, "image_size": self.image_size, "antialias": self.antialias,
                "num_steps_wait": self.num_steps_wait, "max_steps": self.max_steps or suites.max_steps(self.suite),
                "seed": self.seed, "prompt": self.prompt, **source}


def task_names(suite: str) -> list[str]:
    """The suite's task names (LIBERO's BDDL problem names), by index."""
    return [t.name for t in suites.benchmark(suite).tasks]


def episodes(config: LiberoEvalConfig) -> list[tuple[str, str, int]]:
    """(task name, suite, trial) of every episode, in run order (the resume log's keys)."""
    names = task_names(config.suite)
    return [(names[i], config.suite, trial) for i in config.task_ids for trial in range(config.num_trials)]


def write_results(config: LiberoEvalConfig, records: dict, out_dir: pathlib.Path, metadata: Any) -> dict:
    bench = suites.benchmark(config.suite)
    names = task_names(config.suite)
    done = [records[key] for key in episodes(config) if key in records]
    order = [names[i] for i in config.task_ids]
    rows = summarize(done, order, [config.suite], max_reward=1)
    for row in rows:
        i = names.index(row["task"])
        row.update(task_id=i, prompt=config.prompt or bench.get_task(i).language)
        del row["reached"]  # LIBERO's success is its only rung
    suite_rows = summarize_groups(done, [config.suite], lambda _: config.suite)
    results = {"settings": config.settings(), "tasks": list(config.task_ids), "num_trials": config.num_trials,
               "server_metadata": metadata, "summary": rows, "suite": suite_rows[0] if suite_rows else None,
               "episodes": done}
    tmp = out_dir / (RESULTS_FILE + ".tmp")
    tmp.write_text(json.dumps(results, indent=1, default=str))
    tmp.replace(out_dir / RESULTS_FILE)
    if rows:
        bars = [{**r, "task": f"task {r['task_id']}", "mode": ""} for r in rows]
        bars.append({**results["suite"], "task": "suite", "mode": ""})
        plot_success_rates(bars, out_dir / PLOT_FILE, title=f"{config.suite}: success rate (95% Wilson interval)")
    return results


def _recorded_metadata(out_dir: pathlib.Path) -> Any:
    path = out_dir / RESULTS_FILE
    return json.loads(path.read_text()).get("server_metadata") if path.is_file() else None


def evaluate(config: LiberoEvalConfig, log: Callable[[str], None] = print, *,
             infer: Callable[[dict], dict] | None = None, metadata: Any = None, progress: bool = False) -> dict:
    """Runs every episode not yet in `out_dir`, then writes results.json and the plot. Returns the results.

    infer: query a policy in this process (e.g. `Policy.infer`, with its `metadata`) instead of the server at
    host:port. With nothing left to run, no server is contacted and results.json keeps the metadata recorded
    before. Episodes of another policy than the folder's (its identity in the metadata) are refused; the
    settings are written when the first episode finishes. progress: a bar of episodes and successes."""
    from priorvla_jax.sim.libero import env as env_lib

    out_dir = pathlib.Path(config.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    check_settings(out_dir, config.settings())
    records = load_records(out_dir)
    pending = [key for key in episodes(config) if key not in records]
    video = config.save_videos
    if video and (why := video_support()) is not None:
        log(f"warning: {why}; no videos will be written")
        video = False
    log(f"{config.suite}: {len(episodes(config)) - len(pending)} episodes already done, {len(pending)} to run (replan every "
        f"{config.replan_steps}, cap {config.settings()['max_steps']} steps)")
    client = None
    if not pending:
        metadata = metadata if metadata is not None else _recorded_metadata(out_dir)
    elif infer is None:
        client = sim_evaluate.connect(config.host, config.port, config.api_key, config.connect_timeout, log)
        metadata, infer = client.get_server_metadata(), client.infer
    identity = sim_evaluate.policy_identity(metadata)
    try:
        if pending:
            check_policy(out_dir, identity)
            names = task_names(config.suite)
            ids = {names[i]: i for i in config.task_ids}
            specs = [rollout.EpisodeSpec(key=(task, suite, trial), env_key=ids[task], task=task, mode=suite, seed=trial,
                                         extra={"task_id": ids[task], "suite": suite, "trial": trial})
                     for task, suite, trial in pending]
            sim_evaluate.run_logged(
                specs, lambda task_id: env_lib.LiberoEnv(config.env_config(task_id)),
                infer, out_dir, records, bench=BENCHMARK, num_envs=1,
                video_camera=BENCHMARK.video_camera if video else None, video_size=config.video_size,
                video_name=lambda spec: f"task{spec.extra['task_id']:02d}_trial{spec.seed:02d}.mp4",
                on_first=lambda: record_settings(out_dir, config.settings(), identity=identity),
                describe=lambda spec, r: (f"{spec.mode} task {spec.extra['task_id']} trial {spec.seed}: "
                                          f"success={r['success']} steps={r['steps']}"),
                log=log, progress=progress, k=config.replan_steps, temporal_ensemble=None, noise_seeds=False)
    finally:
        if client is not None:
            client.close()
    return write_results(config, records, out_dir, metadata)
