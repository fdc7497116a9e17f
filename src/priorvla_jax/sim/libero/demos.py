"""Scripted LIBERO demos written as one LeRobot v3.0 dataset in the layout of openpi's LIBERO data
(physical-intelligence/libero), which the project's LIBERO configs and the `libero` policy read:

  image, wrist_image   uint8 [S, S, 3]: agentview and eye-in-hand, upright (rotated 180 degrees, as openpi's
                       client sends them), the requests' images: rendered at R and resized with padding to S
                       (default R 256, S 224: what evaluation sends, so training sees evaluation's pixels;
                       openpi's data holds the 256-px renders, which training resizes to the same 224)
  state                float32 [8]: eef position, eef axis-angle, gripper finger qpos (the request's)
  actions              float32 [7]: the OSC_POSE action taken (deltas, gripper -1 open / +1 closed)
  task                 the task's language (the prompt)

Per task, episodes are trials start_trial, start_trial + 1, ...; only successful ones are kept, until
`num_episodes` per task (or `max_attempts` trials). A trial is, by `init_states`:
  fresh      (default) a new placement, LIBERO's samplers under placement_seed(suite, task, trial) (env.py):
             scenes none of the evaluation's 50 benchmark initial states hold, so an evaluation of a policy
             trained on the demos is not scored on its training scenes;
  benchmark  the task's benchmark initial state `trial`: the states evaluation runs (0-49, LIBERO has no
             others), refused unless `allow_eval_states`.
Resumable through the other demos' staging (sim/demo_writer.py: open_staging, stage_until): every finished
(task, trial) is staged under `<root>.staging/` and not simulated again; the dataset is written from the
staged episodes at the end.
"""

from __future__ import annotations

import json
import pathlib
import time
from typing import Literal

from priorvla_jax.errors import UserError
from priorvla_jax.sim import demo_writer

CAMERAS = ("image", "wrist_image")  # the dataset's image keys = the env's request cameras
# openpi's LIBERO data's feature names (physical-intelligence/libero), which the LIBERO configs read.
OPENPI_LAYOUT = demo_writer.Layout(image_key="{camera}", state_key="state", action_key="actions",
                                   image_names=("height", "width", "channel"), state_names=("state",),
                                   action_names=("actions",))
EVAL_RESOLUTION, EVAL_IMAGE_SIZE = 256, 224  # what evaluation renders and sends (evaluate.py, openpi's)


class DemoSettingsError(UserError, ValueError):
    """A demo flag out of its range, or demos from the scenes evaluation runs without asking for them."""


def stage_name(suite: str, task_id: int) -> str:
    return f"{suite}_task{task_id:02d}"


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
        return demo_writer.stage_until(staging, stage_name(config.suite, config.task_id), trials, num_episodes, run)
    finally:
        for env in envs:
            env.close()


def _trials(init_states: str, start_trial: int, max_attempts: int, allow_eval_states: bool) -> list[int]:
    """The trials tried per task, in order; benchmark states (all of them among evaluation's 0-49) only when
    asked for."""
    if init_states not in ("fresh", "benchmark"):
        raise DemoSettingsError(f"--init-states must be 'fresh' or 'benchmark', got {init_states!r}")
    if start_trial < 0 or max_attempts < 1:
        raise DemoSettingsError(f"--start-trial must be >= 0 and --max-attempts >= 1, got {start_trial} and "
                                f"{max_attempts}")
    from priorvla_jax.sim.libero import env as env_lib

    if init_states == "fresh":
        return list(range(start_trial, start_trial + max_attempts))
    trials = list(range(start_trial, min(start_trial + max_attempts, env_lib.NUM_INIT_STATES)))
    if not trials:
        raise DemoSettingsError(f"--start-trial {start_trial} leaves no benchmark initial state (each task has "
                                f"{env_lib.NUM_INIT_STATES}: 0..{env_lib.NUM_INIT_STATES - 1})")
    if not allow_eval_states:
        raise DemoSettingsError(
            f"--init-states benchmark: initial states {trials[0]}..{trials[-1]} are among the 0-49 the evaluation "
            "runs (scripts/libero/evaluate.py), so a policy trained on them is scored on its training scenes; pass "
            "--allow-eval-states to use them anyway, or use --init-states fresh (new placements, the default)")
    return trials


def _old_settings(staged: dict) -> dict:
    """Settings of a staging made before init_states and image_size were recorded (benchmark states,
    images at their render size), so that a rerun names what changed."""
    return {"init_states": "benchmark", "placement_seeds": None, "image_size": staged.get("resolution"), **staged}


def generate(
    root: str | pathlib.Path,
    suite: str = "libero_object",
    tasks: tuple[int, ...] | None = None,
    num_episodes: int = 10,
    init_states: Literal["fresh", "benchmark"] = "fresh",
    start_trial: int = 0,
    allow_eval_states: bool = False,
    max_attempts: int | None = None,
    resolution: int = EVAL_RESOLUTION,
    image_size: int = EVAL_IMAGE_SIZE,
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
      init_states: "fresh": new placements from LIBERO's samplers, seeded per (task, trial), none of the
        scenes evaluation runs; "benchmark": the task's benchmark initial states, which evaluation runs
        (needs allow_eval_states).
      start_trial: the first trial of every task: a placement seed (fresh) or a benchmark initial state
        (benchmark, 0-49).
      allow_eval_states: allow init_states "benchmark" (demos from evaluation's own initial states).
      max_attempts: trials per task at most (default 2 x num_episodes; benchmark: up to state 49).
      resolution: the cameras' render size (default 256, evaluation's; e.g. 64 with image_size 64 keeps CPU
        runs cheap, but those images are not what evaluation at 256 sends).
      image_size: the stored images' size after resize_with_pad (default 224, evaluation's requests').
      antialias: LIBERO's multisampled rendering (False: about half the rendering cost; pixels differ from
        evaluation's default).
      repo_id: LeRobot repo id in the dataset's metadata.
      workers: simulator processes (one task at a time each); the kept trials do not depend on it.
    """
    from priorvla_jax.sim.libero import env as env_lib
    from priorvla_jax.sim.libero import suites

    out = pathlib.Path(root)
    n_tasks = suites.num_tasks(suite)
    tasks = tuple(range(n_tasks)) if tasks is None else tuple(tasks)
    if not tasks or len(set(tasks)) != len(tasks) or not all(0 <= t < n_tasks for t in tasks):
        raise DemoSettingsError(f"--tasks must be distinct task indices in 0..{n_tasks - 1} of {suite}, got {tasks}")
    if num_episodes < 1 or workers < 1:
        raise DemoSettingsError(f"--num-episodes and --workers must be positive, got {num_episodes} and {workers}")
    trials = _trials(init_states, start_trial, max_attempts or 2 * num_episodes, allow_eval_states)
    configs = {t: env_lib.LiberoConfig(suite=suite, task_id=t, resolution=resolution, image_size=image_size,
                                       antialias=antialias, init_states=init_states) for t in tasks}
    settings = {"benchmark": "libero", "suite": suite, "tasks": list(tasks), "num_episodes": num_episodes,
                "init_states": init_states, "start_trial": start_trial,
                "placement_seeds": env_lib.PLACEMENT_SEEDS if init_states == "fresh" else None,
                "resolution": resolution, "image_size": image_size, "antialias": antialias,
                "max_steps": configs[tasks[0]].episode_cap}
    staging = demo_writer.open_staging(out, settings, fixup=_old_settings)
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
        raise RuntimeError(f"no successful episode in {init_states} trials {trials[0]}..{trials[-1]} for "
                           f"{sorted(n for n, k in short.items() if k == 0)}")
    if short:
        print(f"warning: fewer than {num_episodes} successes in {len(trials)} trials: {short}")
    paths = [demo_writer.stage_path(staging, stage_name(suite, t), trial) for t in tasks for trial in kept[t]]
    (staging / "kept.json").write_text(json.dumps({stage_name(suite, t): k for t, k in kept.items()}))
    print(f"simulated in {time.perf_counter() - t0:.0f} s; writing {len(paths)} episodes to {out}", flush=True)
    # LIBERO's control rate (openpi's LeRobot conversion records 10; its stats do not depend on it).
    demo_writer.write_dataset(out, paths, CAMERAS, repo_id, fps=env_lib.CONTROL_HZ, layout=OPENPI_LAYOUT)
    print(f"done: {out} ({time.perf_counter() - t0:.0f} s)")
    return out
