"""Pretrain the simulated-ALOHA pi0.5 base that the README main job adapts, and export it.

1. Hard train-pool demos of both tasks (TransferCube, Insertion), seeds 0, 1, ... per task (far below the
   evaluation seeds, 10000+), 400-step episodes rendered at 112x112, noise-injected (config.SIM_DEMO_NOISE,
   SIM_DEMO_WINDOW_NOISE in the free-motion windows),
   to data/aloha_sim_hard_train (if missing; resumable; both cores simulate);
2. their norm stats (if missing);
3. on a fresh start, the vision stage (training/vision_stage.py): SigLIP learns the objects' positions
   from labelled Hard train-pool renders (scene seeds 200000+; cached in the run folder);
4. the `pi05_sim_base` config (pi0.5 at 1.55M parameters, random init but for that SigLIP) with the progress
   bar; rerunning resumes from the last checkpoint;
5. export of the last checkpoint to pretrained/pi05_sim_base/: params/ (float32 Orbax, openpi's layout),
   assets/trossen/norm_stats.json and made.json (the recipe, the demo seeds and the final loss).

    python scripts/aloha/pretrain_base.py [--episodes-per-task 100] [--steps 4500]
    python scripts/aloha/pretrain_base.py --export-only     # export the last checkpoint of a run in progress
    python scripts/aloha/pretrain_base.py --init-from pretrained/pi05_sim_base --dataset-root data/aloha_sim_takeover \
        --exp-name takeover --steps 6000 --peak-lr 2e-4   # a new phase on an existing dataset (expert takeovers)

Evaluate the export with serve_policy.py + scripts/evaluate.py (docs/aloha.md gives the commands).
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import shutil
import time
from typing import Literal

from priorvla_jax.training.export import check_replaceable, dir_bytes, export, hardware
from priorvla_jax.training.vision_stage import VisionStageConfig

CONFIG = "pi05_sim_base"
EXP_NAME = "pretrain"


def vision_dir(exp: pathlib.Path) -> pathlib.Path:
    """The vision stage's cache, beside the run folder (the trainer replaces a run folder with no step in it)."""
    return exp.parent / f"{exp.name}.vision_stage"


def continued_file(exp: pathlib.Path) -> pathlib.Path:
    """Where a run started with --init-from records its init (beside the run folder, as the vision stage)."""
    return exp.parent / f"{exp.name}.init_from.json"


def data_record(root: pathlib.Path, info: dict, image_size: tuple[int, int]) -> dict:
    """made.json's data: the demos' settings and seeds, or for a takeover dataset its settings and per task
    and switch step how many takeovers were kept."""
    from priorvla_jax.sim import demo_writer
    from priorvla_jax.sim.aloha import scenes, takeover_demos

    settings = json.loads((demo_writer.staging_dir(root) / "settings.json").read_text())
    out = {"root": str(root), "episodes": info["total_episodes"], "frames": info["total_frames"],
           "image_size": list(image_size)}
    if "checkpoint" in settings:  # sim/aloha/takeover_demos.py
        return {**out, "takeover": settings, "takeovers_kept": takeover_demos.kept_summary(root)}
    seeds = {task: demo_writer.staged_seeds(root, task) for task in scenes.BASE_TASKS}
    return {**out, "mode": "hard", "pool": "train", "seeds_tried": {t: [s[0], s[-1]] for t, s in seeds.items() if s},
            "episode_steps": settings["max_steps"], "noise": settings["noise"],
            "window_noise": settings.get("window_noise", 0.0),
            "hard_scene_revision": settings.get("hard_scene_revision", 1)}


def initial_params(config, exp: pathlib.Path, vision: VisionStageConfig, workers: int) -> dict:
    """Random init (key = the config's seed) with SigLIP from the vision stage, which runs once per run
    folder: its SigLIP and report are cached in <exp>.vision_stage/ (reruns reuse them; delete it to redo
    the stage)."""
    import jax

    from priorvla_jax.models import params_io
    from priorvla_jax.sim.aloha import object_views, scenes
    from priorvla_jax.training import vision_stage

    cache = vision_dir(exp)
    if not (cache / "stage.json").is_file():
        base = config.base
        seeds = range(vision_stage.SCENE_SEED0, vision_stage.SCENE_SEED0 + vision.scenes_per_task)
        size = base.image_resolution[0]
        t0 = time.perf_counter()
        views = object_views.render_views_parallel(scenes.BASE_TASKS, "hard", "train", seeds, vision.views_per_scene,
                                                   size, cameras=tuple(vision.cameras), workers=workers)
        render_s = time.perf_counter() - t0
        train_rows, val_rows = vision_stage.split_scenes(vision.scenes_per_task, len(scenes.BASE_TASKS),
                                                         vision.views_per_scene, vision.val_fraction)
        images, labels, mask, train_rows, val_rows = vision_stage.stack_cameras(
            views, tuple(vision.cameras), train_rows, val_rows, tuple(vision.xy_cameras), vision.xy_repeat)
        img, report = vision_stage.train_localizer(base.siglip_variant, base.vlm.width, images, labels, mask,
                                                   train_rows, val_rows, vision)
        cache.mkdir(parents=True, exist_ok=True)
        params_io.save_params(cache / "siglip", jax.device_get(img))
        report = {"config": dataclasses.asdict(vision), "tasks": list(scenes.BASE_TASKS),
                  "labels": "xyz (m) per object: TransferCube's cube; Insertion's peg, socket",
                  "scene_seeds": [seeds[0], seeds[-1]], "renders": int(len(labels)),
                  "render_seconds": round(render_s, 1), **report}
        (cache / "stage.json").write_text(json.dumps(report, indent=1) + "\n")
        for cam, rmse in report.get("val_rmse_m_by", {}).items():
            cm = [None if r is None else round(100 * r, 2) for r in rmse]
            print(f"  vision stage: held-out localisation RMSE (cm; xyz per object), {cam}: {cm}")
    img = params_io.restore_params(cache / "siglip")
    params = jax.jit(config.build_model().init)(jax.random.key(config.seed))
    params = jax.tree_util.tree_map(lambda x: x, params)
    want = jax.tree_util.tree_structure(params["PaliGemma"]["img"])
    if jax.tree_util.tree_structure(img) != want:
        raise ValueError(f"{cache / 'siglip'} does not match {config.name}'s SigLIP; delete {cache} to rerun the stage")
    params["PaliGemma"]["img"] = jax.tree_util.tree_map(lambda x, ref: jax.numpy.asarray(x, ref.dtype), img,
                                                        params["PaliGemma"]["img"])
    return params


def main(
    episodes_per_task: int = 100,
    steps: int | None = None,
    export_only: bool = False,
    demo_workers: int = 2,
    dataset_root: str | None = None,
    out: str | None = None,
    exp_name: str = EXP_NAME,
    checkpoint_dir: str = "checkpoints",
    assets_dir: str | None = None,
    vision: VisionStageConfig | None = None,
    vision_workers: int = 2,
    weights: Literal["ema", "live"] = "ema",
    demo_noise: float | None = None,
    window_noise: float | None = None,
    init_from: str | None = None,
    peak_lr: float | None = None,
    warmup_steps: int | None = None,
) -> pathlib.Path:
    """Pretrains the simulated pi0.5 base: Hard train-pool demos, the vision stage, training, export.

    Args:
        episodes_per_task: successful Hard train-pool demos per task.
        steps: training steps, the cosine decaying over them (default: the config's).
        export_only: skip demos and training; export the last checkpoint of the run (e.g. while it trains).
        demo_workers: simulator processes for the demos.
        dataset_root: where the demos go (default: the config's, data/aloha_sim_hard_train).
        out: export folder (default: the config's base folder, pretrained/pi05_sim_base).
        exp_name: experiment name under checkpoints/pi05_sim_base/.
        checkpoint_dir: root of the training checkpoints.
        assets_dir: where the demos' norm stats go (default: the config's, assets/pi05_sim_base).
        vision: the vision stage's settings (default: VisionStageConfig()).
        vision_workers: simulator processes for the vision stage's renders.
        weights: what the export holds: "ema" (the run's served weights) or "live" (the optimiser's current
            weights, for probing a run in progress while the EMA still lags; never shipped).
        demo_noise: the demos' arm-joint noise (rad; default: config SIM_DEMO_NOISE).
        window_noise: the demos' noise in the free-motion windows (rad; default: config SIM_DEMO_WINDOW_NOISE).
        init_from: start the run from these weights (a folder holding params/: an export, or a run's step
            folder) on the dataset already at dataset_root (e.g. demos + expert takeovers written by
            scripts/aloha/takeover_demos.py): no demos are generated and no vision stage runs; the norm
            stats are the init's (its assets/) unless assets_dir holds some; the cosine spans `steps`.
        peak_lr: the schedule's peak learning rate (default: the config's).
        warmup_steps: the schedule's warm-up (default: the config's).
    """
    from priorvla_jax.data.compute_norm_stats import compute_norm_stats
    from priorvla_jax.data.lerobot_source import DatasetSpec
    from priorvla_jax.sim.aloha import demos, scenes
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
    # A run's cosine ends where the run does (a shorter run is annealed, not cut off at high lr).
    config = dataclasses.replace(config, optimizer=dataclasses.replace(config.optimizer,
                                                                       decay_steps=config.num_train_steps))
    if init_from is not None:
        init = pathlib.Path(init_from)
        if not (init / "params").is_dir():
            raise FileNotFoundError(f"--init-from {init}: no params/ there (an export of this script, or a run's "
                                    f"step folder under {checkpoint_dir})")
        if not (root / "meta" / "info.json").is_file():
            raise FileNotFoundError(f"--init-from trains on an existing dataset, and there is none at {root} "
                                    f"(write one with scripts/aloha/takeover_demos.py or generate_demos.py)")
        config = dataclasses.replace(
            config, weights=dataclasses.replace(config.weights, source="checkpoint", path=str(init / "params")))
    schedule = {k: v for k, v in (("peak_lr", peak_lr), ("warmup_steps", warmup_steps)) if v is not None}
    config = dataclasses.replace(config, optimizer=dataclasses.replace(config.optimizer, **schedule))
    if config.optimizer.warmup_steps >= config.optimizer.decay_steps:
        raise ValueError(f"the warm-up ({config.optimizer.warmup_steps} steps) must end before the cosine does "
                         f"({config.optimizer.decay_steps}, = --steps): pass a smaller --warmup-steps")
    out_dir = pathlib.Path(out or config_lib.SIM_BASE_DIR)
    check_replaceable(out_dir)  # now, not after hours of training
    t0 = time.perf_counter()
    h, w = config_lib.SIM_DEMO_SIZE
    exp = experiment_dir(config.checkpoint_dir, config.name, exp_name)
    if not export_only and init_from is not None:
        print(f"[1/5] dataset given: {root}")
        stats = config.data.norm_stats_file()
        if not stats.is_file():
            given = init / "assets" / config.data.resolved_asset_id() / "norm_stats.json"
            if not given.is_file():
                raise FileNotFoundError(f"no norm stats at {stats} nor with the init weights at {given}: the "
                                        f"weights were trained with some; pass --assets-dir with them")
            print(f"[2/5] norm stats of the init weights: {given} -> {stats}")
            stats.parent.mkdir(parents=True, exist_ok=True)
            shutil.copy(given, stats)
        else:
            print(f"[2/5] norm stats found at {stats}")
        resume = bool(saved_steps(exp))
        if not resume:
            made_init = init / "made.json"
            exp.parent.mkdir(parents=True, exist_ok=True)
            continued_file(exp).write_text(json.dumps(
                {"init_from": str(init.resolve()), "made": json.loads(made_init.read_text()) if made_init.is_file()
                 else None}, indent=1) + "\n")
        print(f"[3/5] no vision stage: continuing from {init}")
        print(f"[4/5] training {config.name} for {config.num_train_steps} steps -> {exp}")
        train(config, resume=resume)
    elif not export_only:
        print(f"[1/5] Hard train-pool demos, {episodes_per_task} per task -> {root}")
        demos.generate(root, tasks=scenes.BASE_TASKS, mode="hard", pool="train", num_episodes=episodes_per_task,
                       start_seed=0, height=h, width=w,
                       noise=config_lib.SIM_DEMO_NOISE if demo_noise is None else demo_noise,
                       window_noise=config_lib.SIM_DEMO_WINDOW_NOISE if window_noise is None else window_noise,
                       workers=demo_workers)
        stats = config.data.norm_stats_file()
        if not stats.is_file():
            print(f"[2/5] norm stats -> {stats}")
            compute_norm_stats(config.data)
        else:
            print(f"[2/5] norm stats found at {stats}")
        resume = bool(saved_steps(exp))
        params = None
        if not resume:
            print(f"[3/5] vision stage -> {vision_dir(exp)}")
            params = initial_params(config, exp, vision or VisionStageConfig(), vision_workers)
        print(f"[4/5] training {config.name} for {config.num_train_steps} steps -> {exp}")
        train(config, resume=resume, params=params)
    if not saved_steps(exp):
        raise FileNotFoundError(f"no checkpoint in {exp} to export: run without --export-only first")
    last = saved_steps(exp)[-1]
    metrics = [json.loads(line) for line in (exp / "metrics.jsonl").read_text().splitlines() if line.strip()]
    metrics = [m for m in metrics if m["step"] <= last]
    info = json.loads((root / "meta" / "info.json").read_text())
    # The schedule and batching as the run itself recorded them (the trainer writes config.json; an
    # --export-only call does not repeat a phase's --steps / --peak-lr).
    run = json.loads((exp / "config.json").read_text())
    made = {
        "config": config.name,
        "model": dataclasses.asdict(config.base),
        "recipe": ("pi0.5 continued from other weights (scripts/aloha/pretrain_base.py --init-from; see continued_from)"
                   if continued_file(exp).is_file() else
                   "pi0.5 from random init, full training (scripts/aloha/pretrain_base.py)"),
        "data": data_record(root, info, (h, w)),
        "discrete_state_input": config.data.discrete_state_input,
        "hardware": hardware(),
        "num_train_steps": run["num_train_steps"],
        "steps": last,
        "batch_size": run["loader"]["global_batch_size"],
        "optimizer": run["optimizer"],
        "ema_decay": run["ema_decay"],
        "final_loss": metrics[-1].get("loss") if metrics else None,
        "params": f"{'EMA' if weights == 'ema' else 'live (not EMA)'} weights, float32",
        "augmentation": {"augment": run["loader"]["augment"], "geometric": run["loader"]["augment_geometric"]},
        "sampling": {"early_frames": run["loader"]["early_frames"], "early_frame_repeat": run["loader"]["early_frame_repeat"]},
    }
    # A run continued from another (scripts/upsample_run.py, or a recipe change mid-run) records its earlier
    # phases in history.json: the export carries them, so the base's made.json tells the whole story.
    if (vision_dir(exp) / "stage.json").is_file():
        made["vision_stage"] = json.loads((vision_dir(exp) / "stage.json").read_text())
    if (exp / "history.json").is_file():
        made["history"] = json.loads((exp / "history.json").read_text())
    if continued_file(exp).is_file():
        made["continued_from"] = json.loads(continued_file(exp).read_text())
    print(f"[5/5] exporting step {last} -> {out_dir}")
    live = None
    if weights == "live":
        import jax
        import numpy as np

        from priorvla_jax.training.trainer import live_params, restore_state

        live = jax.tree.map(np.asarray, live_params(restore_state(config, exp / str(last))))
    export(exp / str(last), out_dir, made, live)
    print(f"done in {time.perf_counter() - t0:.0f} s: {out_dir} ({dir_bytes(out_dir) / 2**20:.1f} MB)")
    return out_dir


if __name__ == "__main__":
    from priorvla_jax.errors import run_cli

    run_cli(main, prog="aloha/pretrain_base.py")
