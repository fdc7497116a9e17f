"""The README's main job: adapt the shipped Meta-World pi0.5 base with PriorVLA to five tasks it never saw, on
the CPU, no downloads, and say how well it does.

1. Easy-scene scripted demos of the ML45 held-out test tasks (bin-picking, box-close, hand-insert, door-lock,
   door-unlock), 5 per task -> data/metaworld_heldout_easy, if missing (seeds from 20000: apart from the
   base's demos, the validation seeds 5000+ and the evaluation seeds 10000+);
2. PriorVLA (`priorvla_mw`) initialised from pretrained/pi05_mw_base (PE = the base's action expert, frozen;
   AE = a copy; fresh queries), trained on all five tasks together (a prompt per task); the base's norm stats
   are reused; a rerun resumes;
3. closed-loop evaluation on new seeds: 10 Easy and 10 Hard (held-out appearance pool) episodes, pooled over
   the five tasks, with videos; prints the success table with Wilson 95% intervals and where the videos are.

It is the grid's runner (src/priorvla_jax/grid.py) on one cell; `--config-name pi05_full_mw` runs the full
fine-tuning baseline the same way, on the same demos, steps and seeds.

    python scripts/quickstart.py [--config-name priorvla_mw] [--demos-per-task 5] [--steps 600]
"""

from __future__ import annotations

import pathlib
import time

CONFIG = "priorvla_mw"
OUT_DIR = "runs/quickstart"
# Training steps of the main job: what fits its ~10 minutes on 2 cores (docs/grid.md has the grid's).
STEPS = 600


def bench_config(config_name: str, demos_per_task: int, steps: int, episodes: int, out_dir: str,
                 save_videos: bool = True, dataset_root: str | None = None, max_steps: int | None = None,
                 num_envs: int = 1):
    from priorvla_jax.grid import GridConfig
    from priorvla_jax.training import config as config_lib
    from priorvla_jax.training.configs import metaworld as mw
    from priorvla_jax.training.configs.base import variant_of

    config_lib.get_config(config_name)  # an unknown name fails here, with the closest names
    if not config_name.endswith("_mw"):
        from priorvla_jax.errors import SettingError

        raise SettingError(f"--config-name {config_name!r} is not a Meta-World config: the main job adapts the "
                           f"Meta-World base with a <variant>_mw config (priorvla_mw, pi05_full_mw, ...)")
    variant = variant_of(config_name, "_mw")
    return GridConfig(
        benchmark="metaworld", out_dir=f"{out_dir}/{config_name}", pool_dir=dataset_root or mw.MW_ADAPT_DATA,
        demos=(demos_per_task,), steps=(steps,), main_methods=(variant,), other_methods=(), other_demos=(),
        include_base=False, main_eval_episodes=episodes, other_eval_episodes=episodes, base_task_episodes=0,
        save_videos=save_videos, max_steps=max_steps, num_envs=num_envs,
    )


def main(config_name: str = CONFIG, demos_per_task: int = 5, steps: int = STEPS, episodes: int = 10,
         out_dir: str = OUT_DIR, save_videos: bool = True, dataset_root: str | None = None,
         max_steps: int | None = None, num_envs: int = 1) -> dict:
    """The README's main job: PriorVLA adapts the shipped Meta-World base to 5 held-out tasks, then evaluated.

    Args:
        config_name: which `<variant>_mw` config to run (pi05_full_mw: the full fine-tuning baseline).
        demos_per_task: Easy demos of each held-out task to adapt on.
        steps: training steps (the learning-rate schedule decays over them).
        episodes: evaluation episodes per mode (Easy, Hard), pooled over the held-out tasks; rounded up to a
            whole number of seeds per task (7 over 5 tasks: 2 seeds each, 10 episodes), as the start says.
        out_dir: the run goes to <out_dir>/<config_name>/ (checkpoints, evaluation folders, report.md).
        save_videos: write every evaluation episode's video.
        dataset_root: where the demos go (default data/metaworld_heldout_easy).
        max_steps: episode cap (default: the base's made.json, 200).
        num_envs: evaluation episodes at once, each env in a worker process (the same records as one at a
            time; on 2 cores one at a time is as fast).
    """
    from priorvla_jax import grid as bm

    bench = bench_config(config_name, demos_per_task, steps, episodes, out_dir, save_videos, dataset_root, max_steps,
                         num_envs)
    base = bench.base_path
    if not (base / "params").is_dir():
        raise FileNotFoundError(f"the pretrained Meta-World base was looked for at {base}/params; it ships with the "
                                f"repository (make it anew with scripts/metaworld/pretrain_base.py)")
    t0 = time.perf_counter()
    per_task = bench.seeds_per_task(episodes)
    ran = per_task * len(bench.tasks)
    rounded = "" if ran == episodes else (f" ({episodes} asked for: {per_task} seeds of each of the {len(bench.tasks)} "
                                          f"tasks, the same seeds in every task)")
    print(f"adapting {base} with {config_name} on {demos_per_task} Easy demos of each of {list(bench.tasks)}, "
          f"{steps} steps; then {ran} Easy + {ran} Hard episodes{rounded} -> {bench.out_dir}", flush=True)
    bm.run(bench, log=lambda m: print(m, flush=True), progress=True)
    (method, regime), = bench.cells()
    record = bm.load_cells(bench)[(method, regime)]
    cell = bench.cell_dir(method, regime)
    checkpoint = pathlib.Path(bench.out_dir) / record["checkpoint"]  # the cell keeps it relative to out_dir
    print(f"\ndone in {time.perf_counter() - t0:.0f} s (training {record['train_s']:.0f} s, evaluation "
          f"{record['eval_s']:.0f} s in the run that made them)\n")
    print("success rate [Wilson 95%] (successes/episodes), new seeds; Hard = held-out appearances:\n")
    print(bm.report_table(bench, {(method, regime): record}))
    print("\nper task:\n")
    print(bm.per_task_table(bench, {(method, regime): record}))
    if save_videos:
        print(f"\nvideos: {cell / 'heldout' / 'videos'}/")
    print(f"filmstrip of a Hard episode: {cell / bm.FILMSTRIP_FILE}")
    print(f"checkpoint: {checkpoint}; serve it:")
    print(f"  python serve_policy.py --config {config_name} --checkpoint {checkpoint} --port 8000")
    print(f"  python scripts/evaluate.py --benchmark metaworld --port 8000 --out-dir eval/{config_name}"
          f"   # its tasks, k, image size, cap from the checkpoint's made.json")
    return record


if __name__ == "__main__":
    from priorvla_jax.errors import run_cli
    from priorvla_jax.training.host_memory import reexec_with_huge_pages

    reexec_with_huge_pages()
    run_cli(main, prog="quickstart.py")
