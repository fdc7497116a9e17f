"""Pretrain the simulated-ALOHA pi0.5 base that the README main job adapts, and export it.

1. Hard train-pool demos of both tasks (TransferCube, Insertion), seeds 0, 1, ... per task (far below the
   evaluation seeds, 10000+), to data/aloha_sim_hard_train (if missing; resumable);
2. their norm stats (if missing);
3. the `pi05_sim_base` config (pi0.5 at 1.55M parameters, from random init) with the progress bar; rerunning
   resumes from the last checkpoint;
4. export of the last checkpoint to pretrained/pi05_sim_base/: params/ (float32 Orbax, openpi's layout),
   assets/trossen/norm_stats.json and made.json (the recipe, the demo seeds and the final loss).

    python scripts/pretrain_sim_base.py [--episodes-per-task 50] [--steps 4000]

Evaluate the export with serve_policy.py + scripts/evaluate.py (docs/sim.md gives the commands).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import shutil
import time

CONFIG = "pi05_sim_base"
EXP_NAME = "pretrain"
MAX_EXPORT_BYTES = 20 * 2**20


def dir_bytes(path: pathlib.Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def export(step_dir: pathlib.Path, out: pathlib.Path, made: dict) -> pathlib.Path:
    """Copy a checkpoint's params/ and assets/ to `out` (replacing it) with made.json; at most 20 MB."""
    tmp = out.parent / f".{out.name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    shutil.copytree(step_dir / "params", tmp / "params")
    shutil.copytree(step_dir / "assets", tmp / "assets")
    (tmp / "made.json").write_text(json.dumps(made, indent=2) + "\n")
    size = dir_bytes(tmp)
    if size > MAX_EXPORT_BYTES:
        raise ValueError(f"export of {step_dir} is {size / 2**20:.1f} MB, over the {MAX_EXPORT_BYTES / 2**20:.0f} MB "
                         f"that may ship in the repository")
    shutil.rmtree(out, ignore_errors=True)
    tmp.rename(out)
    return out


def main(
    episodes_per_task: int = 50,
    steps: int | None = None,
    dataset_root: str | None = None,
    out: str | None = None,
    exp_name: str = EXP_NAME,
    checkpoint_dir: str = "checkpoints",
    assets_dir: str | None = None,
) -> pathlib.Path:
    """Args:
    episodes_per_task: successful Hard train-pool demos per task.
    steps: training steps (default: the config's).
    dataset_root: where the demos go (default: the config's, data/aloha_sim_hard_train).
    out: export folder (default: the config's base folder, pretrained/pi05_sim_base).
    exp_name: experiment name under checkpoints/pi05_sim_base/.
    checkpoint_dir: root of the training checkpoints.
    assets_dir: where the demos' norm stats go (default: the config's, assets/pi05_sim_base).
    """
    from priorvla_jax.data.compute_norm_stats import compute_norm_stats
    from priorvla_jax.data.lerobot_source import DatasetSpec
    from priorvla_jax.sim import demos, scenes
    from priorvla_jax.training import config as config_lib
    from priorvla_jax.training.checkpoints import experiment_dir, saved_steps
    from priorvla_jax.training.trainer import train

    config = config_lib.get_config(CONFIG)
    root = pathlib.Path(dataset_root or config.data.dataset.root)
    config = dataclasses.replace(
        config, exp_name=exp_name, checkpoint_dir=checkpoint_dir,
        data=dataclasses.replace(config.data, dataset=DatasetSpec(root=str(root)),
                                 assets_dir=assets_dir or config.data.assets_dir),
        **({"num_train_steps": steps} if steps is not None else {}),
    )
    out_dir = pathlib.Path(out or config_lib.SIM_BASE_DIR)
    t0 = time.perf_counter()
    h, w = config.base.image_resolution
    print(f"[1/4] Hard train-pool demos, {episodes_per_task} per task -> {root}")
    demos.generate(root, tasks=scenes.TASKS, mode="hard", pool="train",
                   num_episodes=episodes_per_task, start_seed=0, height=h, width=w)
    stats = config.data.norm_stats_file()
    if not stats.is_file():
        print(f"[2/4] norm stats -> {stats}")
        compute_norm_stats(config.data)
    else:
        print(f"[2/4] norm stats found at {stats}")
    exp = experiment_dir(config.checkpoint_dir, config.name, exp_name)
    print(f"[3/4] training {config.name} for {config.num_train_steps} steps -> {exp}")
    result = train(config, resume=bool(saved_steps(exp)))
    last = saved_steps(result["exp_dir"])[-1]
    metrics = [json.loads(line) for line in (result["exp_dir"] / "metrics.jsonl").read_text().splitlines() if line.strip()]
    info = json.loads((root / "meta" / "info.json").read_text())
    seeds = {task: demos.staged_seeds(root, task) for task in scenes.TASKS}
    made = {
        "config": config.name,
        "model": dataclasses.asdict(config.base),
        "recipe": "pi0.5 from random init, full training (scripts/pretrain_sim_base.py)",
        "data": {"root": str(root), "mode": "hard", "pool": "train", "episodes": info["total_episodes"],
                 "frames": info["total_frames"], "seeds_tried": {t: [s[0], s[-1]] for t, s in seeds.items() if s},
                 "image_size": [h, w]},
        "steps": last,
        "batch_size": config.loader.global_batch_size,
        "optimizer": dataclasses.asdict(config.optimizer),
        "ema_decay": config.ema_decay,
        "final_loss": metrics[-1].get("loss") if metrics else None,
        "params": "EMA weights, float32",
    }
    print(f"[4/4] exporting step {last} -> {out_dir}")
    export(result["exp_dir"] / str(last), out_dir, made)
    print(f"done in {time.perf_counter() - t0:.0f} s: {out_dir} ({dir_bytes(out_dir) / 2**20:.1f} MB)")
    return out_dir


if __name__ == "__main__":
    import tyro

    tyro.cli(main)
