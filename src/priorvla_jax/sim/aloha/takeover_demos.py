"""Expert takeover demos (`takeover`) from a base policy's own episodes, written as one LeRobot v3.0 dataset,
optionally after the scripted-expert demos a base was trained on (one dataset to continue training on).

Per task, seeds start_seed, start_seed + 1, ... (train pool, below the evaluation seeds 10000+ and apart
from the validation seeds a base's settings are chosen on): the policy drives each seed once and the
expert takes over at every switch step the episode reaches; the successful takeovers are kept (the
expert's part only, from the switch step to the step cap). Resumable like the demos: every finished seed
is staged under `<root>.staging/` (one npz per successful takeover, one json per seed) and not redone.
"""

from __future__ import annotations

import json
import pathlib
import time

import numpy as np

from priorvla_jax.sim import demo_writer

SEED_RECORD = "{task}_seed_{seed:010d}.json"
TAKEOVER_FILE = "{task}_seed_{seed:010d}_from_{step:03d}.npz"


def run_seed(env, infer, seed: int, switches: tuple[int, ...], k: int, temporal_ensemble: float | None,
             staging: pathlib.Path) -> dict:
    """Drives seed once, runs the takeover at every switch reached, stages the successful ones; returns
    (and stages) the seed's record: per switch reached, the takeover's success and reward."""
    from priorvla_jax.sim.aloha import takeover

    task = env.config.task
    snaps = takeover.drive(env, infer, seed, list(switches), k, temporal_ensemble)
    record = {"task": task, "seed": seed, "policy_reached": sorted(snaps), "takeovers": {}}
    for step, snap in snaps.items():
        ep = takeover.run_takeover(env, snap)
        record["takeovers"][str(step)] = {"success": bool(ep.success), "max_reward": int(ep.max_reward),
                                          "frames": len(ep.actions)}
        if ep.success:
            demo_writer.save_staged(staging / TAKEOVER_FILE.format(task=task, seed=seed, step=step), ep)
    tmp = staging / (SEED_RECORD.format(task=task, seed=seed) + ".tmp")
    tmp.write_text(json.dumps(record))
    tmp.replace(staging / SEED_RECORD.format(task=task, seed=seed))
    return record


def kept_summary(root: str | pathlib.Path) -> dict:
    """{task: {switch step: [kept, tried]}} over the seeds staged for the dataset at root."""
    out: dict = {}
    for f in sorted(demo_writer.staging_dir(pathlib.Path(root)).glob("*_seed_*.json")):
        rec = json.loads(f.read_text())
        for step, r in rec["takeovers"].items():
            cell = out.setdefault(rec["task"], {}).setdefault(step, [0, 0])
            cell[0] += int(r["success"])
            cell[1] += 1
    return {task: dict(sorted(cells.items(), key=lambda kv: int(kv[0]))) for task, cells in out.items()}


def parse_task_switches(entries: tuple[str, ...], tasks: tuple[str, ...]) -> dict[str, tuple[int, ...]]:
    """{task: switch steps} from entries "task=60,100,130" (tasks among `tasks`, each at most once)."""
    out: dict[str, tuple[int, ...]] = {}
    for entry in entries:
        task, sep, steps = entry.partition("=")
        try:
            parsed = tuple(sorted(int(x) for x in steps.split(","))) if sep else ()
        except ValueError:
            parsed = ()
        if task not in tasks or task in out or not parsed or min(parsed) < 0:
            raise ValueError(f"task_switches entry {entry!r}: expected 'task=step,step,...' with steps >= 0, "
                             f"once per task, for a task among {tasks}")
        out[task] = parsed
    return out


def generate(
    root: str | pathlib.Path,
    checkpoint: str,
    config_name: str = "pi05_sim_base",
    tasks: tuple[str, ...] = ("transfer_cube", "insertion"),
    seeds_per_task: int = 40,
    start_seed: int = 1000,
    switches: tuple[int, ...] = (60, 100, 130, 160, 200, 240),
    task_switches: tuple[str, ...] = (),
    execute_steps: int = 10,
    temporal_ensemble: float | None = 0.01,
    num_denoise_steps: int = 10,
    mode: str = "hard",
    pool: str = "train",
    height: int = 112,
    width: int = 112,
    cameras: tuple[str, ...] = ("cam_high", "cam_left_wrist", "cam_right_wrist"),
    with_demos: str | None = None,
    repo_id: str = "priorvla/aloha_sim_takeover",
    progress: bool = True,
) -> pathlib.Path:
    """Write the takeover dataset at `root` (no work if it is complete). Returns root.

    Args:
      root: dataset folder to write.
      checkpoint: the policy whose episodes the expert takes over (a folder with params/ and assets/, e.g.
        an export of scripts/aloha/pretrain_base.py).
      config_name: the policy's config.
      tasks: any of takeover.TASKS.
      seeds_per_task: seeds the policy drives per task (each gives up to len(switches) takeovers).
      start_seed: first seed of every task (keep the range below the evaluation seeds 10000+ and off the
        demos' seeds and the validation seeds 5000+).
      switches: steps at which the expert takes over, each from the policy's own state there.
      task_switches: per-task switch steps instead of `switches`, as "task=60,100,130" (e.g. Insertion,
        whose re-plan keeps the expert's phase durations, so that takeovers after ~130 run out of time).
      execute_steps: k, actions executed per chunk, as in closed-loop evaluation.
      temporal_ensemble: ACT's ensembling weight m (None: each chunk's own first k actions).
      num_denoise_steps: the policy's flow-matching steps per query.
      mode: "easy" or "hard" scenes.
      pool: Hard's appearance pool ("train" for training data).
      height: camera image height (the base's demos': 112).
      width: camera image width.
      cameras: cameras recorded (and sent to the policy).
      with_demos: a demos dataset root (sim/aloha/demos.py) whose staged successful episodes are written first,
        so the dataset holds the demos and the takeovers.
      repo_id: LeRobot repo id in the dataset's metadata.
      progress: show a progress bar per task.
    """
    from tqdm import tqdm

    from priorvla_jax.serving.policy import Policy
    from priorvla_jax.sim.aloha import env as env_lib
    from priorvla_jax.sim.aloha import scenes, takeover

    out = pathlib.Path(root)
    bad = [t for t in tasks if t not in takeover.TASKS]
    if not tasks or bad:
        raise ValueError(f"tasks must be among {takeover.TASKS}, got {tasks}")
    if seeds_per_task < 1 or not switches or min(switches) < 0:
        raise ValueError(f"need seeds_per_task >= 1 and switch steps >= 0, got {seeds_per_task} and {switches}")
    per_task = {task: tuple(sorted(switches)) for task in tasks} | parse_task_switches(task_switches, tasks)
    ckpt = pathlib.Path(checkpoint)
    if not (ckpt / "params").is_dir():
        raise FileNotFoundError(f"no policy at {ckpt}: expected {ckpt / 'params'} (an export of "
                                f"scripts/aloha/pretrain_base.py, or a training checkpoint's step folder)")
    demo_files = []
    if with_demos is not None:
        demo_staging = demo_writer.staging_dir(pathlib.Path(with_demos))
        demo_files = sorted(p for p in demo_staging.glob("*_seed_*.npz") if bool(np.load(p)["success"]))
        if not demo_files:
            raise FileNotFoundError(f"no staged successful demos in {demo_staging} (with_demos={with_demos})")
    made = ckpt / "made.json"
    settings = {"checkpoint": str(ckpt.resolve()), "policy_steps": json.loads(made.read_text()).get("steps")
                if made.is_file() else None, "config": config_name, "tasks": list(tasks), "start_seed": start_seed,
                "switches": sorted(switches), "execute_steps": execute_steps, "temporal_ensemble": temporal_ensemble,
                "num_denoise_steps": num_denoise_steps, "mode": mode, "pool": pool, "height": height, "width": width,
                "cameras": list(cameras), "with_demos": with_demos}
    if task_switches:  # only then: a staging folder made without them keeps its settings
        settings["task_switches"] = {t: list(v) for t, v in per_task.items()}
    staging = demo_writer.open_staging(out, settings)
    if staging is None:  # the dataset is complete
        return out
    policy = Policy.from_checkpoint(config_name, ckpt, param_dtype="float32", num_steps=num_denoise_steps)
    t0, kept = time.perf_counter(), []
    for task in tasks:
        env = env_lib.AlohaSimEnv(env_lib.SimConfig(task=task, cameras=tuple(cameras), height=height, width=width,
                                                    scene=scenes.SceneConfig(mode=mode, pool=pool)))
        bar = tqdm(range(start_seed, start_seed + seeds_per_task), desc=f"{task} takeovers", unit="seed",
                   disable=not progress)
        ok = tried = 0
        try:
            for seed in bar:
                rec_file = staging / SEED_RECORD.format(task=task, seed=seed)
                rec = (json.loads(rec_file.read_text()) if rec_file.is_file() else
                       run_seed(env, policy.infer, seed, per_task[task], execute_steps, temporal_ensemble,
                                staging))
                for step, r in sorted(rec["takeovers"].items(), key=lambda kv: int(kv[0])):
                    tried += 1
                    if r["success"]:
                        ok += 1
                        kept.append(staging / TAKEOVER_FILE.format(task=task, seed=seed, step=int(step)))
                bar.set_postfix(kept=f"{ok}/{tried}")
        finally:
            env.close()
    if not kept:
        raise RuntimeError(f"no successful takeover in {seeds_per_task} seeds per task of {tasks}")
    print(f"{len(kept)} takeovers kept in {time.perf_counter() - t0:.0f} s; writing them"
          f"{f' after {len(demo_files)} demos' if demo_files else ''} to {out}")
    demo_writer.write_dataset(out, demo_files + kept, tuple(cameras), repo_id, fps=env_lib.CONTROL_HZ)
    print(f"done: {out}")
    return out
