"""Pretrain the Meta-World pi0.5 base in one run from a fresh clone, and export it.

1. scripted demos of the base's tasks (sim/metaworld/tasks.BASE_TASKS, ML45 train tasks only) in Easy and
   Hard train-pool scenes, seeds 0, 1, ... per task and mode (below the validation seeds, 5000+, and the
   evaluation seeds, 10000+), noise-injected, rendered at 112x112 -> data/metaworld_base (if missing;
   resumable; both cores simulate);
2. their norm stats (if missing);
3. the `pi05_mw_base` config (pi0.5 at ~1.8M parameters from random init), resumable;
4. export of the last checkpoint (EMA weights) to pretrained/pi05_mw_base/: params/, assets/metaworld/
   norm_stats.json and made.json (the recipe, the demo seeds, the final loss and the evaluation settings
   that scripts/evaluate.py reads).

    python scripts/metaworld/pretrain_base.py [--steps 6000] [--demos-per-mode 15]
    python scripts/metaworld/pretrain_base.py --export-only      # export the last checkpoint of a run in progress
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import time

from priorvla_jax.training.export import check_replaceable, dir_bytes, export, hardware, run_metrics

CONFIG = "pi05_mw_base"
EXP_NAME = "pretrain"


def eval_settings(config, execute_steps: int) -> dict:
    """What an evaluation of this base must use (scripts/evaluate.py reads it from made.json / metadata)."""
    from priorvla_jax.sim.metaworld import env as env_lib
    from priorvla_jax.training.configs import metaworld as mw_config

    h, w = mw_config.MW_DEMO_SIZE
    return {"benchmark": "metaworld", "execute_steps": execute_steps, "temporal_ensemble": None,
            "max_steps": env_lib.MAX_STEPS, "height": h, "width": w, "cameras": list(mw_config.MW_CAMERAS)}


def main(
    steps: int | None = None,
    demos_per_mode: int | None = None,
    export_only: bool = False,
    demo_workers: int = 2,
    dataset_root: str | None = None,
    out: str | None = None,
    exp_name: str = EXP_NAME,
    checkpoint_dir: str = "checkpoints",
    assets_dir: str | None = None,
    demo_noise: float | None = None,
    peak_lr: float | None = None,
    batch_size: int | None = None,
    execute_steps: int | None = None,
) -> pathlib.Path:
    """Pretrains the Meta-World base: demos, norm stats, training, export.

    Args:
        steps: training steps, the cosine decaying over them (default: the config's).
        demos_per_mode: successful demos per task in each scene mode (default: config MW_DEMOS_PER_MODE).
        export_only: skip demos and training; export the last checkpoint of the run.
        demo_workers: simulator processes for the demos.
        dataset_root: where the demos go (default: the config's, data/metaworld_base).
        out: export folder (default: pretrained/pi05_mw_base).
        exp_name: experiment name under checkpoints/pi05_mw_base/.
        checkpoint_dir: root of the training checkpoints.
        assets_dir: where the demos' norm stats go (default: the config's, assets/pi05_mw_base).
        demo_noise: std of the demos' hand-motion noise (default: config MW_DEMO_NOISE).
        peak_lr: the schedule's peak learning rate (default: the config's).
        batch_size: global batch size (default: the config's).
        execute_steps: actions executed per query that made.json tells evaluations to use (default: config
            MW_EXECUTE_STEPS, chosen on train-pool validation seeds).
    """
    from priorvla_jax import paths
    from priorvla_jax.data.compute_norm_stats import compute_norm_stats
    from priorvla_jax.data.lerobot_source import DatasetSpec
    from priorvla_jax.sim.metaworld import demos
    from priorvla_jax.sim.metaworld import tasks as mw_tasks
    from priorvla_jax.training import config as config_lib
    from priorvla_jax.training.checkpoints import experiment_dir, saved_steps
    from priorvla_jax.training.configs import metaworld as mw_config
    from priorvla_jax.training.trainer import train

    config = config_lib.get_config(CONFIG)
    root = pathlib.Path(dataset_root or config.data.dataset.root)
    config = dataclasses.replace(
        config, exp_name=exp_name, checkpoint_dir=checkpoint_dir,
        data=dataclasses.replace(config.data, dataset=DatasetSpec(root=str(root)),
                                 assets_dir=assets_dir or config.data.assets_dir),
        **({"num_train_steps": steps} if steps is not None else {}),
    )
    optimizer = dataclasses.replace(config.optimizer, decay_steps=config.num_train_steps,
                                    **({"peak_lr": peak_lr} if peak_lr is not None else {}))
    if optimizer.warmup_steps >= optimizer.decay_steps:
        raise ValueError(f"the warm-up ({optimizer.warmup_steps} steps) must end before the cosine does "
                         f"({optimizer.decay_steps}, = --steps)")
    loader = config.loader if batch_size is None else dataclasses.replace(config.loader, global_batch_size=batch_size)
    config = dataclasses.replace(config, optimizer=optimizer, loader=loader)
    out_dir = pathlib.Path(out or paths.shipped(mw_config.MW_BASE_DIR))
    check_replaceable(out_dir)  # now, not after hours of training
    per_mode = demos_per_mode or mw_config.MW_DEMOS_PER_MODE
    noise = mw_config.MW_DEMO_NOISE if demo_noise is None else demo_noise
    h, w = mw_config.MW_DEMO_SIZE
    exp = experiment_dir(config.checkpoint_dir, config.name, exp_name)
    t0 = time.perf_counter()
    timings = {}
    if not export_only:
        print(f"[1/4] demos: {len(mw_tasks.BASE_TASKS)} tasks x {mw_config.MW_DEMO_MODES} x {per_mode} -> {root}")
        demos.generate(root, tasks=mw_tasks.BASE_TASKS, modes=mw_config.MW_DEMO_MODES, pool="train",
                       num_episodes=per_mode, start_seed=0, height=h, width=w, cameras=mw_config.MW_CAMERAS,
                       noise=noise, workers=demo_workers)
        # What the dataset took when it was made (a rerun that finds it spends ~0 s here).
        timings["demos_s"] = demos.sim_demos.demo_seconds(root) or round(time.perf_counter() - t0, 1)
        stats = config.data.norm_stats_file()
        if not stats.is_file():
            print(f"[2/4] norm stats -> {stats}")
            compute_norm_stats(config.data)
        else:
            print(f"[2/4] norm stats found at {stats}")
        t1 = time.perf_counter()
        print(f"[3/4] training {config.name} for {config.num_train_steps} steps -> {exp}")
        train(config, resume=bool(saved_steps(exp)))
        timings["train_s"] = round(time.perf_counter() - t1, 1)
    if not saved_steps(exp):
        raise FileNotFoundError(f"no checkpoint in {exp} to export: run without --export-only first")
    last = saved_steps(exp)[-1]
    metrics = run_metrics(exp, last)
    info = json.loads((root / "meta" / "info.json").read_text())
    settings = json.loads((demos.sim_demos.staging_dir(root) / "settings.json").read_text())
    run = json.loads((exp / "config.json").read_text())
    made = {
        "config": config.name,
        "model": dataclasses.asdict(config.base),
        "recipe": "pi0.5 from random init, full training (scripts/metaworld/pretrain_base.py)",
        "tasks": list(mw_tasks.BASE_TASKS),
        "data": {"root": str(root), "episodes": info["total_episodes"], "frames": info["total_frames"], **settings},
        "discrete_state_input": config.data.discrete_state_input,
        "hardware": hardware(),
        "num_train_steps": run["num_train_steps"],
        "steps": last,
        "batch_size": run["loader"]["global_batch_size"],
        "optimizer": run["optimizer"],
        "ema_decay": run["ema_decay"],
        "final_loss": metrics[-1].get("loss") if metrics else None,
        "params": "EMA weights, float32",
        "augmentation": {"augment": run["loader"]["augment"], "geometric": run["loader"]["augment_geometric"]},
        "evaluation": eval_settings(config, execute_steps or mw_config.MW_EXECUTE_STEPS),
        "timings": timings,
    }
    print(f"[4/4] exporting step {last} -> {out_dir}")
    export(exp / str(last), out_dir, made)
    print(f"done in {time.perf_counter() - t0:.0f} s: {out_dir} ({dir_bytes(out_dir) / 2**20:.1f} MB)")
    return out_dir


if __name__ == "__main__":
    from priorvla_jax.errors import run_cli
    from priorvla_jax.training.host_memory import reexec_with_huge_pages

    reexec_with_huge_pages()
    run_cli(main, prog="metaworld/pretrain_base.py")
