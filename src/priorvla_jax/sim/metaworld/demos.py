"""Scripted Meta-World demos, written as one LeRobot v3.0 dataset (the ALOHA demos' staging and writer).

Per task and scene mode, episodes are seeds start_seed, start_seed + 1, ...; only successful ones are
kept, until `num_episodes` successes per task and mode (or `max_attempts` seeds). Resumable: every finished seed is staged under
`<root>.staging/` and not redone on a rerun; the dataset is written from the staged episodes at the end.
Each episode carries its task's prompt. Workers simulate whole (task, mode) cells, so the kept seeds are
the first successes in seed order whatever the number of workers.
"""

from __future__ import annotations

import json
import pathlib
import time

from priorvla_jax.errors import SettingError
from priorvla_jax.sim import demo_writer


def stage_name(task: str, mode: str) -> str:
    return f"{task}_{mode}"


def _simulate_task(config, seeds: list[int], num_episodes: int, noise: float, staging: pathlib.Path) -> list[int]:
    """Stages seeds in order until num_episodes successes (reusing staged ones); returns the kept seeds."""
    from priorvla_jax.sim.metaworld import env as env_lib
    from priorvla_jax.sim.metaworld import experts

    env = None

    def run(seed):
        nonlocal env
        env = env or env_lib.MetaWorldEnv(config)
        return experts.run_expert(env, seed, noise=noise)

    try:
        return demo_writer.stage_until(staging, stage_name(config.task, config.scene.mode), seeds, num_episodes, run)
    finally:
        if env is not None:
            env.close()


def generate(
    root: str | pathlib.Path,
    tasks: tuple[str, ...] | None = None,
    modes: tuple[str, ...] = ("easy", "hard"),
    pool: str = "train",
    num_episodes: int = 30,
    start_seed: int = 0,
    max_attempts: int | None = None,
    height: int = 112,
    width: int = 112,
    cameras: tuple[str, ...] = ("corner",),
    noise: float = 0.0,
    max_steps: int | None = None,
    repo_id: str = "priorvla/metaworld_sim",
    workers: int = 2,
) -> pathlib.Path:
    """Write the dataset at `root` (no work if it is complete). Returns root.

    Args:
      root: dataset folder to write.
      tasks: Meta-World task names (without "-v3"); default: the base's pretraining tasks (tasks.BASE_TASKS).
      modes: scene modes, each with num_episodes per task: "easy" (stock scene), "hard" (randomised
        appearance from `pool`).
      pool: Hard's appearance pool: "train" for demos, "eval" for out-of-distribution evaluation.
      num_episodes: successful episodes to keep per task and mode.
      start_seed: first seed of every task (keep demo seeds below the validation seeds, 5000+, and the
        evaluation seeds, 10000+).
      max_attempts: seeds tried per task at most (default 2 x num_episodes).
      height: camera image height.
      width: camera image width.
      cameras: which cameras to record (env.CAMERAS names).
      noise: std of the Gaussian noise on the executed hand motion (experts.run_expert); 0 = the expert's.
      max_steps: episode cap (default: the env's, 200).
      repo_id: LeRobot repo id in the dataset's metadata.
      workers: simulator processes (one task at a time each).
    """
    from priorvla_jax.sim.metaworld import env as env_lib
    from priorvla_jax.sim.metaworld import scenes
    from priorvla_jax.sim.metaworld import tasks as tasks_lib

    tasks = tuple(tasks) if tasks else tasks_lib.BASE_TASKS
    for t in tasks:
        tasks_lib.check_task(t)
    if len(set(tasks)) != len(tasks):
        raise SettingError(f"tasks must be distinct, got {tasks}")
    if num_episodes < 1 or workers < 1:
        raise SettingError(f"num_episodes and workers must be positive, got {num_episodes} and {workers}")
    out = pathlib.Path(root)
    max_steps = max_steps or env_lib.MAX_STEPS
    max_attempts = max_attempts or 2 * num_episodes
    if not modes or len(set(modes)) != len(modes) or not set(modes) <= {"easy", "hard"}:
        raise SettingError(f"modes must be distinct names from ('easy', 'hard'), got {modes}")
    cells = [(t, m) for t in tasks for m in modes]
    configs = {(t, m): env_lib.MetaWorldConfig(task=t, cameras=tuple(cameras), height=height, width=width,
                                               scene=scenes.SceneConfig(mode=m, pool=pool), max_steps=max_steps)
               for t, m in cells}
    settings = {"benchmark": "metaworld", "tasks": list(tasks), "modes": list(modes), "pool": pool, "height": height,
                "width": width, "cameras": list(cameras), "start_seed": start_seed, "noise": noise,
                "max_steps": max_steps, "num_episodes": num_episodes}
    if "hard" in modes:
        settings["hard_scene_revision"] = scenes.HARD_SCENE_REVISION
    staging = demo_writer.open_staging(out, settings)
    if staging is None:
        return out
    seeds = list(range(start_seed, start_seed + max_attempts))
    t0 = time.perf_counter()
    kept: dict[tuple[str, str], list[int]] = {}
    if workers == 1:
        for cell in cells:
            kept[cell] = _simulate_task(configs[cell], seeds, num_episodes, noise, staging)
            print(f"{stage_name(*cell)}: {len(kept[cell])} kept", flush=True)
    else:
        import concurrent.futures
        import multiprocessing

        # spawn: the parent may hold EGL/XLA state that fork would copy in a broken state.
        with concurrent.futures.ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as ex:
            futures = {c: ex.submit(_simulate_task, configs[c], seeds, num_episodes, noise, staging) for c in cells}
            for cell in cells:
                kept[cell] = futures[cell].result()
                print(f"{stage_name(*cell)}: {len(kept[cell])} kept", flush=True)
    short = {stage_name(*c): len(k) for c, k in kept.items() if len(k) < num_episodes}
    if any(n == 0 for n in short.values()):
        raise RuntimeError(f"no successful episode in seeds {seeds[0]}..{seeds[-1]} for {sorted(short)}")
    if short:
        print(f"warning: fewer than {num_episodes} successes in {max_attempts} seeds: {short}")
    paths = [demo_writer.stage_path(staging, stage_name(*c), s) for c in cells for s in kept[c]]
    (staging / "kept.json").write_text(json.dumps({stage_name(*c): k for c, k in kept.items()}))
    print(f"simulated in {time.perf_counter() - t0:.0f} s; writing {len(paths)} episodes to {out}", flush=True)
    demo_writer.write_dataset(out, paths, tuple(cameras), repo_id, fps=env_lib.CONTROL_HZ)
    demo_writer.record_seconds(out, time.perf_counter() - t0)
    print(f"done: {out} ({time.perf_counter() - t0:.0f} s)")
    return out
