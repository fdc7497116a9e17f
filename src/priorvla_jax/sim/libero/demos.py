"""Scripted LIBERO demos written as one LeRobot v3.0 dataset in the layout of openpi's LIBERO data
(physical-intelligence/libero), which the project's LIBERO configs and the `libero` policy read:

  image, wrist_image   uint8 [R, R, 3]: agentview and eye-in-hand, upright (rotated 180 degrees, as openpi's
                       client sends them; R = the render resolution, openpi's data: 256)
  state                float32 [8]: eef position, eef axis-angle, gripper finger qpos (the request's)
  actions              float32 [7]: the OSC_POSE action taken (deltas, gripper -1 open / +1 closed)
  task                 the task's language (the prompt)

Per task, episodes are the task's benchmark initial states start_trial, start_trial + 1, ...; only
successful ones are kept, until `num_episodes` per task (or `max_attempts` states). Resumable through the
other demos' staging (sim/demos.py: open_staging, stage_until): every finished (task, trial) is staged
under `<root>.staging/` and not simulated again; the dataset is written from the staged episodes at the end.
"""

from __future__ import annotations

import json
import pathlib
import time

import numpy as np

from priorvla_jax.sim import demos as sim_demos

FPS = 20  # LIBERO's control rate (openpi's LeRobot conversion records 10; its stats do not depend on it)
CAMERAS = ("image", "wrist_image")  # the dataset's image keys = the env's request cameras
IMAGE_WRITER_THREADS = 2


def stage_name(suite: str, task_id: int) -> str:
    return f"{suite}_task{task_id:02d}"


def _features(states: np.ndarray, actions: np.ndarray, images: dict) -> dict:
    """openpi's LIBERO features for one staged episode's arrays."""
    return {
        **{c: {"dtype": "image", "shape": images[c].shape[1:], "names": ["height", "width", "channel"]}
           for c in CAMERAS},
        "state": {"dtype": "float32", "shape": states.shape[1:], "names": ["state"]},
        "actions": {"dtype": "float32", "shape": actions.shape[1:], "names": ["actions"]},
    }


def write_dataset(root: pathlib.Path, staged: list[pathlib.Path], repo_id: str, fps: int = FPS) -> None:
    """The LeRobot v3.0 dataset (lerobot's own writer) of the staged successful episodes, in order. Frame t
    holds the request seen before step t (state, images) and the action taken at t. Written into the staging
    folder, then renamed to `root` (sim/demos.py: publishing)."""
    if not staged:
        raise ValueError(f"no staged episodes to write to {root}")
    with sim_demos.publishing(root) as partial:
        _write_lerobot(partial, staged, repo_id, fps)


def _write_lerobot(root: pathlib.Path, staged: list[pathlib.Path], repo_id: str, fps: int) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds, features = None, None
    for path in staged:
        prompt, states, actions, images = sim_demos._read_staged(path, CAMERAS)
        shapes = _features(states, actions, images)
        if ds is None:
            features = shapes
            ds = LeRobotDataset.create(repo_id, fps=fps, features=features, root=root, use_videos=False,
                                       image_writer_threads=IMAGE_WRITER_THREADS)
        elif shapes != features:
            raise ValueError(f"staged episode {path} has the features {shapes}, expected the first episode's "
                             f"({staged[0]}) {features}")
        for t in range(len(states)):
            ds.add_frame({"image": images["image"][t], "wrist_image": images["wrist_image"][t],
                          "state": states[t], "actions": actions[t], "task": prompt})
        ds.save_episode()
    ds.finalize()


def _simulate_task(config, trials: list[int], num_episodes: int, staging: pathlib.Path) -> list[int]:
    """Stages trials in order until num_episodes successes (reusing staged ones); returns the kept trials.
    The env is made only when a trial is not staged yet."""
    from priorvla_jax.sim.libero import env as env_lib
    from priorvla_jax.sim.libero import experts

    envs = []

    def run(trial: int):
        if not envs:
            envs.append(env_lib.LiberoEnv(config))
        return experts.run_expert(envs[0], trial)

    try:
        return sim_demos.stage_until(staging, stage_name(config.suite, config.task_id), trials, num_episodes, run)
    finally:
        for env in envs:
            env.close()


def generate(
    root: str | pathlib.Path,
    suite: str = "libero_object",
    tasks: tuple[int, ...] | None = None,
    num_episodes: int = 10,
    start_trial: int = 0,
    max_attempts: int | None = None,
    resolution: int = 128,
    antialias: bool = True,
    repo_id: str = "priorvla/libero_sim",
    workers: int = 1,
) -> pathlib.Path:
    """Write the dataset at `root` (no work if it is complete). Returns root.

    Args:
      root: dataset folder to write.
      suite: a LIBERO suite whose tasks the experts solve (libero_object, libero_spatial, or a LIBERO-PRO
        variant of them with the same goals).
      tasks: task indices in the suite; None: every task.
      num_episodes: successful episodes to keep per task.
      start_trial: the first benchmark initial state of every task (an evaluation runs states 0-49:
        demos from the same states are not held out).
      max_attempts: initial states tried per task at most (default 2 x num_episodes, at most 50 states).
      resolution: image size of both cameras (openpi's data: 256; 128 keeps CPU runs cheap: the server
        resizes every image to the model's 224 anyway).
      antialias: LIBERO's multisampled rendering (False: about half the rendering cost).
      repo_id: LeRobot repo id in the dataset's metadata.
      workers: simulator processes (one task at a time each); the kept trials do not depend on it.
    """
    from priorvla_jax.sim.libero import env as env_lib
    from priorvla_jax.sim.libero import suites

    out = pathlib.Path(root)
    n_tasks = suites.num_tasks(suite)
    tasks = tuple(range(n_tasks)) if tasks is None else tuple(tasks)
    if not tasks or len(set(tasks)) != len(tasks) or not all(0 <= t < n_tasks for t in tasks):
        raise ValueError(f"tasks must be distinct task indices in 0..{n_tasks - 1} of {suite}, got {tasks}")
    if num_episodes < 1 or workers < 1:
        raise ValueError(f"num_episodes and workers must be positive, got {num_episodes} and {workers}")
    max_attempts = max_attempts or 2 * num_episodes
    trials = list(range(start_trial, min(start_trial + max_attempts, env_lib.NUM_INIT_STATES)))
    if not trials:
        raise ValueError(f"start_trial {start_trial} leaves no initial state (each task has {env_lib.NUM_INIT_STATES})")
    configs = {t: env_lib.LiberoConfig(suite=suite, task_id=t, resolution=resolution, image_size=resolution,
                                       antialias=antialias) for t in tasks}
    settings = {"benchmark": "libero", "suite": suite, "tasks": list(tasks), "num_episodes": num_episodes,
                "start_trial": start_trial, "resolution": resolution, "antialias": antialias,
                "max_steps": configs[tasks[0]].episode_cap}
    staging = sim_demos.open_staging(out, settings)
    if staging is None:  # the dataset is complete
        return out
    t0 = time.perf_counter()
    kept: dict[int, list[int]] = {}
    if workers == 1:
        for t in tasks:
            kept[t] = _simulate_task(configs[t], trials, num_episodes, staging)
            print(f"{stage_name(suite, t)}: {len(kept[t])} kept", flush=True)
    else:
        import concurrent.futures
        import multiprocessing

        # spawn: the parent may hold EGL/XLA state that fork would copy in a broken state.
        with concurrent.futures.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as ex:
            futures = {t: ex.submit(_simulate_task, configs[t], trials, num_episodes, staging) for t in tasks}
            for t in tasks:
                kept[t] = futures[t].result()
                print(f"{stage_name(suite, t)}: {len(kept[t])} kept", flush=True)
    short = {stage_name(suite, t): len(k) for t, k in kept.items() if len(k) < num_episodes}
    if any(n == 0 for n in short.values()):
        raise RuntimeError(f"no successful episode in initial states {trials[0]}..{trials[-1]} for {sorted(short)}")
    if short:
        print(f"warning: fewer than {num_episodes} successes in {len(trials)} initial states: {short}")
    paths = [sim_demos.stage_path(staging, stage_name(suite, t), trial) for t in tasks for trial in kept[t]]
    (staging / "kept.json").write_text(json.dumps({stage_name(suite, t): k for t, k in kept.items()}))
    print(f"simulated in {time.perf_counter() - t0:.0f} s; writing {len(paths)} episodes to {out}", flush=True)
    write_dataset(out, paths, repo_id)
    print(f"done: {out} ({time.perf_counter() - t0:.0f} s)")
    return out
