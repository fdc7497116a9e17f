"""Scripted-expert ALOHA demonstrations (TransferCube / Insertion), written as one LeRobot v3.0 dataset.

Per task, episodes are seeds start_seed, start_seed + 1, ...; only successful ones are kept, until
`num_episodes` successes per task (or `max_attempts` seeds). Resumable through the core's staging
(sim/demo_writer.py): every finished seed (success or failure) is staged under `<root>.staging/` and not
redone; the dataset is written from the staged episodes at the end, never over a folder the writer did not
make. Each episode carries its task's prompt, so one dataset can mix both tasks.
"""

from __future__ import annotations

import pathlib
import time

import numpy as np

from priorvla_jax.errors import SettingError
from priorvla_jax.sim import demo_writer
from priorvla_jax.sim.demo_writer import open_staging, stage_path, write_dataset

# Per-process simulators of worker processes, one per SimConfig.
_WORKER_ENVS: dict = {}


def _simulate(config, seed: int, noise: float, window_noise: float, path: pathlib.Path) -> bool:
    """Runs the expert for one seed and stages it; returns whether it succeeded (in any process)."""
    from priorvla_jax.sim.aloha import env as env_lib
    from priorvla_jax.sim.aloha import experts

    env = _WORKER_ENVS.get(config)
    if env is None:
        env = _WORKER_ENVS[config] = env_lib.AlohaSimEnv(config)
    ep = experts.run_expert(env, seed, noise=noise, window_noise=window_noise)
    demo_writer.save_staged(path, ep)
    return bool(ep.success)


def _revision_hint(staged: dict, settings: dict) -> str:
    old, new = staged.get("hard_scene_revision"), settings.get("hard_scene_revision")
    if old is None or new is None or old == new:
        return ""
    return (f" (its Hard scenes are revision {old}, the simulator's are {new}: scenes.HARD_SCENE_REVISION says"
            " what changed; the episodes must be rendered again)")


def generate(
    root: str | pathlib.Path,
    tasks: tuple[str, ...] = ("transfer_cube",),
    mode: str = "easy",
    pool: str = "train",
    num_episodes: int = 50,
    start_seed: int = 0,
    max_attempts: int | None = None,
    height: int = 224,
    width: int = 224,
    cameras: tuple[str, ...] = ("cam_high", "cam_left_wrist", "cam_right_wrist"),
    repo_id: str = "priorvla/aloha_sim",
    progress: bool = True,
    noise: float = 0.0,
    window_noise: float = 0.0,
    max_steps: int | None = None,
    workers: int = 1,
) -> pathlib.Path:
    """Write the dataset at `root` (no work if it is complete). Returns root.

    Args:
      root: dataset folder to write (must not exist yet, unless it is a finished run's output).
      tasks: "transfer_cube" and/or "insertion"; each episode carries its task's prompt.
      mode: "easy" (stock scene) or "hard" (randomised, RoboTwin-2.0-style).
      pool: Hard's appearance pool: "train" for demos, "eval" for out-of-distribution evaluation.
      num_episodes: successful episodes to keep per task.
      start_seed: first seed of every task; seeds are consecutive (keep them below the evaluation seeds,
        10000+).
      max_attempts: seeds tried per task at most (default 2 x num_episodes).
      height: camera image height.
      width: camera image width.
      cameras: which of cam_high, cam_left_wrist, cam_right_wrist to record.
      repo_id: LeRobot repo id in the dataset's metadata.
      progress: show a progress bar per task.
      noise: arm-joint noise (rad) on the executed commands, recorded actions stay the expert's
        (experts.run_expert); 0 = plain replays.
      window_noise: the arm-joint noise (rad) in the tasks' free-motion windows (experts.NOISE_WINDOWS), if
        larger than `noise`.
      max_steps: episode length (default: the env's, 400).
      workers: simulator processes (each renders its own episodes); the kept seeds do not depend on it.
    """
    from tqdm import tqdm

    from priorvla_jax.sim.aloha import env as env_lib
    from priorvla_jax.sim.aloha import scenes

    out = pathlib.Path(root)
    if num_episodes < 1:
        raise SettingError(f"num_episodes must be positive, got {num_episodes}")
    if not tasks or len(set(tasks)) != len(tasks):
        raise SettingError(f"tasks must be distinct names from {scenes.TASKS}, got {tasks}")
    if workers < 1:
        raise SettingError(f"workers must be at least 1, got {workers}")
    max_steps = max_steps or env_lib.MAX_STEPS
    configs = {task: env_lib.SimConfig(task=task, cameras=tuple(cameras), height=height, width=width,
                                       scene=scenes.SceneConfig(mode=mode, pool=pool), max_steps=max_steps)
               for task in tasks}
    staging = demo_writer.staging_dir(out)
    settings = {"tasks": list(tasks), "mode": mode, "pool": pool, "height": height, "width": width,
                "cameras": list(cameras), "start_seed": start_seed, "noise": noise, "window_noise": window_noise,
                "max_steps": max_steps}
    if mode == "hard":
        settings["hard_scene_revision"] = scenes.HARD_SCENE_REVISION

    def fixup(staged: dict) -> dict:
        staged.setdefault("window_noise", 0.0)  # staged before window noise existed: there was none
        if staged.get("mode") == "hard":
            staged.setdefault("hard_scene_revision", 1)  # staged before revisions were recorded
        return staged

    if open_staging(out, settings, fixup=fixup, hint=_revision_hint) is None:
        return out
    max_attempts = max_attempts or 2 * num_episodes
    kept: list[pathlib.Path] = []
    t0, new = time.perf_counter(), 0
    pool_ctx = None
    if workers > 1:
        import concurrent.futures
        import multiprocessing

        # spawn: the parent may hold EGL/XLA state that fork would copy in a broken state.
        pool_ctx = concurrent.futures.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"))
    try:
        for task, config in configs.items():
            kept_task = []
            bar = tqdm(total=num_episodes, desc=f"{task}/{mode} demos", unit="ep", disable=not progress)
            seed, end = start_seed, start_seed + max_attempts
            # Rounds of as many seeds as successes are still missing: the kept seeds are the first
            # num_episodes successes in seed order, whatever the number of workers.
            while len(kept_task) < num_episodes and seed < end:
                batch = list(range(seed, min(seed + num_episodes - len(kept_task), end)))
                seed = batch[-1] + 1
                todo = {s: stage_path(staging, task, s) for s in batch if not stage_path(staging, task, s).is_file()}
                if pool_ctx is None:
                    done = {s: _simulate(config, s, noise, window_noise, p) for s, p in todo.items()}
                else:
                    futures = {s: pool_ctx.submit(_simulate, config, s, noise, window_noise, p) for s, p in todo.items()}
                    done = {s: f.result() for s, f in futures.items()}
                new += len(done)
                for s in batch:
                    path = stage_path(staging, task, s)
                    if done[s] if s in done else bool(np.load(path)["success"]):
                        kept_task.append(path)
                        bar.update(1)
                bar.set_postfix(seed=seed - 1, kept=len(kept_task))
            bar.close()
            if not kept_task:
                raise RuntimeError(f"no successful {task} episode in seeds {start_seed}..{start_seed + max_attempts - 1}")
            if len(kept_task) < num_episodes:
                print(f"warning: only {len(kept_task)} {task} successes in {max_attempts} seeds")
            kept += kept_task
    finally:
        if pool_ctx is not None:
            pool_ctx.shutdown(cancel_futures=True)
        for env in _WORKER_ENVS.values():
            env.close()
        _WORKER_ENVS.clear()
    print(f"{new} episodes simulated in {time.perf_counter() - t0:.0f} s; writing {len(kept)} to {out}")
    write_dataset(out, kept, tuple(cameras), repo_id, fps=env_lib.CONTROL_HZ)
    print(f"done: {out}")
    return out
