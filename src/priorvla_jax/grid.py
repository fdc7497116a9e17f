"""The paper's comparison at CPU scale: adapt a shipped base to tasks it never saw, from Easy demos only, with
PriorVLA, pi0.5 full fine-tuning and (few-shot) the ablations; evaluate every policy in Easy and in Hard
(held-out appearance pool) on those tasks, and on the base's own tasks in Hard (how much of the prior
survives).

Two benchmarks (`Suite`): "metaworld" (the base `pi05_mw_base`, adapted on the five ML45 held-out test tasks
together, a prompt per task; regimes of 5, 10 and 50 demos per task) and "aloha" (`pi05_sim_base`, adapted
on TransferCube mirrored; 10 and 50).

A grid of cells (method, regime): the regime "standard" has the pool's demos (the largest count), each
"fewshot<n>" a seeded subset of n demos of every task; every method of a regime starts from the same base,
sees the same demos and trains the same steps with the same schedule. The row "base" is the shipped base
itself, not adapted. Everything runs in this process: training with the trainer, evaluation through
`Policy.infer` (the requests and replies the websocket would carry).

Layout of `out_dir` (every step resumes: a finished cell is skipped, a half-trained run continues, an
evaluation reruns only the episodes it has not logged). The small files (grid.json, the cell.json and
filmstrip.png of every cell, report.md/png) are what a commit keeps, so that a grid fills up over several
runs on any machine; the rest is remade when missing:

    grid.json                              the grid's settings (a changed setting is refused)
    data/easy/                             the Easy demo pool (LeRobot v3.0), seeds pool_seed, pool_seed + 1, ...
    checkpoints/<config>/<regime>/         the training runs
    cells/<method>/<regime>/heldout/       sim/evaluate.py's folder: the held-out tasks, Easy and Hard
    cells/<method>/<regime>/base_tasks/    the base's tasks in Hard
    cells/<method>/<regime>/cell.json      written when the cell is finished: settings, timings, summaries
    cells/<method>/<regime>/filmstrip.png  one Hard episode of a headline method, frame by frame
    report.md, report.png                  the tables and the plot, rendered from the cell.json files
"""

from __future__ import annotations

from collections.abc import Callable
import dataclasses
import json
import math
import os
import pathlib
import time

import numpy as np

from priorvla_jax import paths
from priorvla_jax.errors import SettingError
from priorvla_jax.sim import episode_log
from priorvla_jax.sim.media import plot_success_rates

BASE_METHOD = "base"  # the row of the shipped base, not adapted
STANDARD = "standard"  # the regime of STANDARD_DEMOS demos per task
CELL_FILE = "cell.json"
FILMSTRIP_FILE = "filmstrip.png"
SETTINGS_FILE = "grid.json"
# The settings file's name in a grid folder made before it was renamed; read when SETTINGS_FILE is absent.
OLD_SETTINGS_FILE = "benchmark.json"
REPORT_FILE = "report.md"
REPORT_PLOT = "report.png"
TABLE_BEGIN, TABLE_END = "<!-- benchmark table: begin -->", "<!-- benchmark table: end -->"
FILMSTRIP_FRAMES = 8
FILMSTRIP_SIZE = (128, 128)  # a frame's (height, width) in the filmstrip


@dataclasses.dataclass(frozen=True)
class Suite:
    """What the grid needs of one benchmark (sim/benchmarks.py has what its evaluation needs).

    Attributes:
        benchmark: the sim/benchmarks.py name.
        heldout_tasks: the tasks the base never saw, that the methods adapt to.
        config_suffix: the family of the methods' registered configs (`priorvla` + "_mw").
        base_config: the shipped base's config.
        base_dir: the shipped base's folder.
        demos: demos per task of each regime, ascending (the last is the pool: "standard").
        steps: training steps of each regime.
        other_demos: the few-shot regimes where the other methods (ablations, LoRA) run.
        base_task_episodes: Hard episodes on the base's tasks per policy, pooled over the tasks.
        make_demos: (root, tasks, episodes per task, start seed) -> the Easy demo pool.
    """

    benchmark: str
    heldout_tasks: tuple[str, ...]
    config_suffix: str
    base_config: str
    base_dir: str
    demos: tuple[int, ...]
    steps: tuple[int, ...]
    other_demos: tuple[int, ...]
    base_task_episodes: int
    make_demos: Callable[[pathlib.Path, tuple[str, ...], int, int], pathlib.Path]

    @property
    def base_tasks(self) -> tuple[str, ...]:
        from priorvla_jax.sim import benchmarks

        return benchmarks.get(self.benchmark).base_tasks


def _metaworld() -> Suite:
    from priorvla_jax.sim.metaworld import tasks
    from priorvla_jax.training.configs import metaworld as mw

    def make_demos(root, task_names, num_episodes, start_seed):
        from priorvla_jax.sim.metaworld import demos

        h, w = mw.MW_DEMO_SIZE
        return demos.generate(root, tasks=task_names, modes=("easy",), num_episodes=num_episodes,
                              start_seed=start_seed, height=h, width=w, cameras=mw.MW_CAMERAS,
                              noise=mw.MW_DEMO_NOISE, workers=2)

    return Suite(benchmark="metaworld", heldout_tasks=tasks.ml45_split()["test"], config_suffix="_mw",
                 base_config="pi05_mw_base", base_dir=mw.MW_BASE_DIR, demos=(5, 10, 50),
                 steps=(mw.MW_ADAPT_STEPS,) * 3, other_demos=(10,), base_task_episodes=60, make_demos=make_demos)


def _aloha() -> Suite:
    from priorvla_jax.sim.aloha import scenes
    from priorvla_jax.training.configs import aloha as al

    def make_demos(root, task_names, num_episodes, start_seed):
        from priorvla_jax.sim.aloha import demos

        h, w = al.SIM_DEMO_SIZE
        return demos.generate(root, tasks=task_names, mode="easy", num_episodes=num_episodes,
                              start_seed=start_seed, height=h, width=w, workers=2, progress=False)

    return Suite(benchmark="aloha", heldout_tasks=scenes.DOWNSTREAM_TASKS, config_suffix="_sim",
                 base_config="pi05_sim_base", base_dir=al.SIM_BASE_DIR, demos=(10, 50), steps=(600, 600),
                 other_demos=(10,), base_task_episodes=100, make_demos=make_demos)


_SUITES = {"metaworld": _metaworld, "aloha": _aloha}


def suite(name: str) -> Suite:
    if name not in _SUITES:
        raise SettingError(f"unknown benchmark {name!r}; the grid runs {list(_SUITES)}")
    return _SUITES[name]()


STANDARD_DEMOS = 50  # demos per task of the paper's standard regime; fewer is few-shot, more "large"


def regime_name(n: int) -> str:
    """The regime of n demos per task: "fewshot<n>" below STANDARD_DEMOS, "standard" at it, "large<n>" above."""
    if n == STANDARD_DEMOS:
        return STANDARD
    return f"fewshot{n}" if n < STANDARD_DEMOS else f"large{n}"


@dataclasses.dataclass(frozen=True)
class GridConfig:
    """The grid. Defaults: the benchmark's (`Suite`); 100 evaluation episodes per mode for the two headline
    methods (and the base), 50 for the rest, pooled over the held-out tasks.

    Attributes:
        benchmark: "metaworld" or "aloha".
        out_dir: where the demos, runs, evaluations and the report go (default grid_results/<benchmark>).
        tasks: the held-out tasks to adapt to, all in one run (default: the benchmark's).
        demos: demos per task of each regime, ascending (default: the benchmark's); the largest is the whole
            pool, the others seeded subsets of n demos of every task; regimes are named "fewshot<n>" (n < 50),
            "standard" (50) or "large<n>".
        steps: training steps of each regime, one per `demos` entry (default: the benchmark's); the
            learning-rate schedule decays over them.
        pool_dir: where the Easy demo pool goes (default <out_dir>/data/easy; runs that share it must ask
            for the same demos).
        pool_seed: first seed of the pool; apart from the base's demos (0+), the validation seeds (5000+) and
            the evaluation seeds (eval_seed+).
        main_methods: the headline variants (configs `<variant><suffix>`), run in every regime.
        other_methods: the other variants, run in the `other_demos` regimes.
        other_demos: the regimes (by demos per task) where the other methods run (default: the benchmark's).
        include_base: also evaluate the shipped base itself (row "base").
        main_eval_episodes: evaluation episodes per mode for the main methods and the base, pooled over the
            tasks (split evenly, rounded up).
        other_eval_episodes: the same for the other methods.
        base_tasks: the base's tasks that the forgetting evaluation runs (default: all of them).
        base_task_episodes: Hard episodes on those tasks per policy, pooled (default: the benchmark's; 0
            skips the forgetting evaluation).
        eval_seed: first evaluation seed.
        execute_steps: actions executed per query (default: the base's made.json, chosen on validation seeds).
        max_steps: episode cap (default: the base's made.json).
        save_videos: also write every evaluation episode's video (cells/<method>/<regime>/<what>/videos/).
        base_dir: the base (params/, assets/, made.json; default the benchmark's shipped one); a path into the
            shipped folders is found from any directory (`base_path`), another one is relative to the cwd.
        only: run just these cells, "<method>/<regime>" (the base: "base/none"); () runs the grid.
        num_envs: evaluation episodes at once, each env in a worker process (EvalConfig.num_envs: the records
            are the same as one at a time; on 2 cores one at a time is as fast, docs/training.md).
    """

    benchmark: str = "metaworld"
    out_dir: str | None = None
    tasks: tuple[str, ...] | None = None
    demos: tuple[int, ...] | None = None
    steps: tuple[int, ...] | None = None
    pool_dir: str | None = None
    pool_seed: int = 20_000
    main_methods: tuple[str, ...] = ("priorvla", "pi05_full")
    other_methods: tuple[str, ...] = (
        "pi05_lora",
        "priorvla_no_pe",
        "priorvla_frozen_vit",
        "priorvla_random_pe",
        "priorvla_trainable_pe",
    )
    other_demos: tuple[int, ...] | None = None
    include_base: bool = True
    main_eval_episodes: int = 100
    other_eval_episodes: int = 50
    base_tasks: tuple[str, ...] | None = None
    base_task_episodes: int | None = None
    eval_seed: int = 10_000
    execute_steps: int | None = None
    max_steps: int | None = None
    save_videos: bool = False
    base_dir: str | None = None
    only: tuple[str, ...] = ()
    num_envs: int = 1

    def __post_init__(self):
        s = suite(self.benchmark)
        out_dir = self.out_dir or f"grid_results/{self.benchmark}"
        defaults = {"out_dir": out_dir, "pool_dir": str(pathlib.Path(out_dir) / "data" / "easy"),
                    "tasks": s.heldout_tasks, "demos": s.demos, "steps": s.steps if self.demos is None else None,
                    "other_demos": s.other_demos, "base_tasks": s.base_tasks,
                    "base_task_episodes": s.base_task_episodes, "base_dir": s.base_dir}
        for name, value in defaults.items():
            if getattr(self, name) is None:
                object.__setattr__(self, name, value)
        if self.steps is None:
            raise SettingError(f"with demos={self.demos}, give steps too (one per regime)")
        from priorvla_jax.sim import benchmarks

        bench = benchmarks.get(self.benchmark)
        unknown = [t for t in self.tasks if t not in bench.tasks]
        if unknown or not self.tasks:
            raise SettingError(f"unknown {self.benchmark} tasks {unknown or '()'}; tasks: {list(bench.tasks)}")
        not_base = [t for t in self.base_tasks if t not in bench.base_tasks]
        if not_base or not self.base_tasks:
            raise SettingError(f"base_tasks {not_base or '()'} are not the base's tasks: {list(bench.base_tasks)}")
        seen = [t for t in self.tasks if t in bench.base_tasks]
        if seen:
            raise SettingError(f"tasks {seen} are the base's own pretraining tasks, not held-out ones; the "
                             f"benchmark's held-out tasks: {list(s.heldout_tasks)}")
        if not self.demos or list(self.demos) != sorted(set(self.demos)) or self.demos[0] < 1:
            raise SettingError(f"demos must be distinct positive counts in ascending order, got {self.demos}")
        if len(self.steps) != len(self.demos) or min(self.steps) < 1:
            raise SettingError(f"steps must give a positive count per regime ({len(self.demos)}: demos "
                             f"{self.demos}), got {self.steps}")
        bad = [n for n in self.other_demos if n not in self.demos]
        if bad:
            raise SettingError(f"other_demos {bad} are not regimes of demos={self.demos}")
        for name in ("main_methods", "other_methods"):
            self._check_methods(getattr(self, name), name, s.config_suffix)
        if min(self._episode_counts()) < 1 or self.base_task_episodes < 0:
            raise SettingError(f"main_eval_episodes and other_eval_episodes must be positive and base_task_episodes "
                             f"at least 0, got {self._episode_counts()} and {self.base_task_episodes}")
        eval_end = self.eval_seed + max(self.seeds_per_task(n) for n in self._episode_counts())
        pool_end = self.pool_seed + 4 * max(self.demos)  # the seeds the pool may try
        if self.pool_seed < eval_end and self.eval_seed < pool_end:
            raise SettingError(f"the demo pool's seeds [{self.pool_seed}, {pool_end}) may overlap the evaluation "
                             f"seeds [{self.eval_seed}, {eval_end})")
        known = {f"{m}/{r}" for m, r in self.cells()}
        unknown = [c for c in self.only if c not in known]
        if unknown:
            raise SettingError(f"unknown cells {unknown}; the grid has {sorted(known)}")

    @staticmethod
    def _check_methods(methods, field, suffix):
        from priorvla_jax.models import variants

        bad = [m for m in methods if m not in variants.VARIANTS]
        if bad:
            raise SettingError(f"{field}: {bad} are not model variants (configs are <variant>{suffix}); variants: "
                             f"{sorted(variants.VARIANTS)}")

    def _episode_counts(self) -> tuple[int, ...]:
        return (self.main_eval_episodes, self.other_eval_episodes)

    @property
    def suite(self) -> Suite:
        return suite(self.benchmark)

    def config_name(self, method: str) -> str:
        return self.suite.base_config if method == BASE_METHOD else method + self.suite.config_suffix

    def regimes(self) -> tuple[str, ...]:
        return tuple(regime_name(n) for n in self.demos)

    def regime_demos(self, regime: str) -> int:
        return dict(zip(self.regimes(), self.demos))[regime]

    def regime_steps(self, regime: str) -> int:
        return dict(zip(self.regimes(), self.steps))[regime]

    def cells(self) -> list[tuple[str, str]]:
        """(method, regime) in run order; the base's cell has regime "none"."""
        out = [(BASE_METHOD, "none")] if self.include_base else []
        for n, regime in zip(self.demos, self.regimes()):
            methods = self.main_methods + (self.other_methods if n in self.other_demos else ())
            out += [(m, regime) for m in methods]
        return out

    def selected_cells(self) -> list[tuple[str, str]]:
        return [c for c in self.cells() if not self.only or f"{c[0]}/{c[1]}" in self.only]

    def is_main(self, method: str) -> bool:
        return method in self.main_methods or method == BASE_METHOD

    def seeds_per_task(self, episodes: int) -> int:
        return math.ceil(episodes / len(self.tasks))

    def eval_seeds(self, method: str) -> tuple[int, ...]:
        n = self.seeds_per_task(self.main_eval_episodes if self.is_main(method) else self.other_eval_episodes)
        return tuple(range(self.eval_seed, self.eval_seed + n))

    def base_task_seeds(self) -> tuple[int, ...]:
        n = math.ceil(self.base_task_episodes / len(self.base_tasks))
        return tuple(range(self.eval_seed, self.eval_seed + n))

    @property
    def base_path(self) -> pathlib.Path:
        """The base's folder as the runner opens it (the shipped base from the repository, whatever the cwd)."""
        return pathlib.Path(paths.shipped(self.base_dir))

    def cell_dir(self, method: str, regime: str) -> pathlib.Path:
        return pathlib.Path(self.out_dir) / "cells" / method / regime


def train_config(bench: GridConfig, method: str, regime: str):
    """The method's registered `<variant><suffix>` config on the regime's demos, for the regime's steps."""
    from priorvla_jax.data.lerobot_source import DatasetSpec
    from priorvla_jax.training import config as config_lib

    c = config_lib.get_config(bench.config_name(method))
    steps = bench.regime_steps(regime)
    optimizer = dataclasses.replace(
        c.optimizer, decay_steps=steps, warmup_steps=min(c.optimizer.warmup_steps, max(1, steps // 10))
    )
    n = bench.regime_demos(regime)
    # The largest regime is the whole pool; the others n seeded demos of every task.
    dataset = DatasetSpec(root=bench.pool_dir, episodes_per_task=None if n == max(bench.demos) else n,
                          episode_seed=0)
    return dataclasses.replace(
        c,
        exp_name=regime,
        checkpoint_dir=str(pathlib.Path(bench.out_dir) / "checkpoints"),
        num_train_steps=steps,
        optimizer=optimizer,
        data=dataclasses.replace(c.data, dataset=dataset, base_checkpoint_dir=str(bench.base_path)),
        weights=dataclasses.replace(c.weights, path=str(bench.base_path / "params")),
    )


def _trained_checkpoint(bench: GridConfig, method: str, regime: str, log,
                        progress: bool = False) -> tuple[pathlib.Path, float]:
    from priorvla_jax.training import checkpoints
    from priorvla_jax.training.trainer import train

    config = train_config(bench, method, regime)
    exp = checkpoints.experiment_dir(config.checkpoint_dir, config.name, config.exp_name)
    done = checkpoints.saved_steps(exp)
    if not done or done[-1] < config.num_train_steps:
        log(f"training {config.name} ({regime}, {bench.regime_demos(regime)} demos per task) for "
            f"{config.num_train_steps} steps")
        train(config, resume=bool(done), progress=progress)
    return exp / str(config.num_train_steps), train_seconds(exp, config.num_train_steps)


def train_seconds(exp: pathlib.Path, last: int) -> float:
    """The training's time as its metrics log measured it (the run `exp` up to step `last`): the sum over
    logged intervals of steps / steps_per_s, so a run resumed in another process (or after a killed session)
    counts every segment. A step logged twice (a segment killed after its last checkpoint, replayed on resume)
    counts once, at its last measurement."""
    from priorvla_jax.training.export import run_metrics

    rows = {}
    for n, rec in enumerate(run_metrics(exp, last), 1):
        if "steps_per_s" not in rec:
            raise SettingError(f"{exp / 'metrics.jsonl'}:{n}: a metrics record without 'steps_per_s': {rec}")
        rows[int(rec["step"])] = float(rec["steps_per_s"])
    total, prev = 0.0, 0
    for step in sorted(rows):
        total, prev = total + (step - prev) / rows[step], step
    return total


def eval_seconds(*eval_dirs: pathlib.Path) -> float:
    """The evaluation's time: the sum of its finished episodes' own wall_s (sim/episode_log.py's records), so
    an evaluation resumed in another process counts every episode once (loading and compiling the policy
    are not counted)."""
    return sum(r["wall_s"] for d in eval_dirs for r in episode_log.load_records(d).values())


def evaluations(bench: GridConfig, method: str, cell: pathlib.Path) -> dict:
    """The cell's two evaluations: the held-out tasks (Easy and Hard) and the base's tasks (Hard)."""
    from priorvla_jax.sim.evaluate import EvalConfig

    common = dict(benchmark=bench.benchmark, execute_steps=bench.execute_steps, max_steps=bench.max_steps,
                  hard_pool="eval", save_videos=bench.save_videos, num_envs=bench.num_envs)
    out = {"heldout": EvalConfig(out_dir=str(cell / "heldout"), tasks=bench.tasks, modes=("easy", "hard"),
                                 seeds=bench.eval_seeds(method), **common)}
    if bench.base_task_episodes:
        out["base_tasks"] = EvalConfig(out_dir=str(cell / "base_tasks"), tasks=bench.base_tasks, modes=("hard",),
                                       seeds=bench.base_task_seeds(), **common)
    return out


def run_cell(bench: GridConfig, method: str, regime: str, log: Callable[[str], None] = print,
             progress: bool = False) -> dict:
    """Trains (unless the base) and evaluates one cell, with progress bars if `progress`; writes and returns
    its cell.json record."""
    from priorvla_jax.serving.policy import Policy
    from priorvla_jax.sim.evaluate import evaluate

    cell = bench.cell_dir(method, regime)
    if (cell / CELL_FILE).is_file():
        return json.loads((cell / CELL_FILE).read_text())
    config_name = bench.config_name(method)
    if method == BASE_METHOD:
        checkpoint, train_s = bench.base_path, 0.0
    else:
        checkpoint, train_s = _trained_checkpoint(bench, method, regime, log, progress)
    policy = Policy.from_checkpoint(config_name, checkpoint, param_dtype="float32")
    summaries, settings = {}, {}
    for what, eval_config in evaluations(bench, method, cell).items():
        log(f"evaluating {method}/{regime}: {what} ({len(eval_config.episodes())} episodes)")
        results = evaluate(eval_config, log=lambda _: None, infer=policy.infer, metadata=policy.metadata,
                           progress=progress)
        summaries[what], settings[what] = results["summary"], results["settings"]
    eval_s = eval_seconds(*(cell / what for what in summaries))
    if bench.is_main(method) and method != BASE_METHOD:
        write_filmstrip(bench, policy, settings["heldout"], cell / FILMSTRIP_FILE)
    record = {
        "benchmark": bench.benchmark,
        "method": method,
        "regime": regime,
        "config": config_name,
        # The base as configured; a trained cell's checkpoint relative to out_dir (machine-independent).
        "checkpoint": bench.base_dir if method == BASE_METHOD else os.path.relpath(checkpoint, bench.out_dir),
        "demos_per_task": 0 if method == BASE_METHOD else bench.regime_demos(regime),
        "steps": 0 if method == BASE_METHOD else bench.regime_steps(regime),
        "train_s": round(train_s, 1),
        "eval_s": round(eval_s, 1),
        "evaluation": {k: settings["heldout"].get(k) for k in ("execute_steps", "max_steps", "height", "width")},
        **summaries,
    }
    cell.mkdir(parents=True, exist_ok=True)
    tmp = cell / (CELL_FILE + ".tmp")
    tmp.write_text(json.dumps(record, indent=1))
    tmp.replace(cell / CELL_FILE)
    return record


def write_filmstrip(bench: GridConfig, policy, settings: dict, path: pathlib.Path) -> pathlib.Path:
    """One Hard episode of the first held-out task on the first evaluation seed, run after the evaluation
    (the policy's noise draws, hence perhaps the outcome, differ from the evaluation's run of that seed; the
    outcome is recorded beside it): FILMSTRIP_FRAMES frames evenly spaced from the first to the last."""
    from PIL import Image

    from priorvla_jax.sim import benchmarks
    from priorvla_jax.sim.rollout import run_episode

    b = benchmarks.get(bench.benchmark)
    task, seed = bench.tasks[0], bench.eval_seed
    h, w, k = settings["height"], settings["width"], settings["execute_steps"]
    env = b.make_env(task, "hard", "eval", tuple(settings["cameras"]), h, w, settings["max_steps"], None)
    try:
        record, frames = run_episode(env, policy.infer, task, "hard", seed, k, b.video_camera, FILMSTRIP_SIZE,
                                     settings.get("temporal_ensemble"), b.action_dim)
    finally:
        env.close()
    picks = np.linspace(0, len(frames) - 1, min(FILMSTRIP_FRAMES, len(frames))).round().astype(int)
    strip = np.concatenate([np.asarray(frames[i], np.uint8) for i in picks], axis=1)
    path.parent.mkdir(parents=True, exist_ok=True)
    Image.fromarray(strip).save(path)
    meta = {"task": task, "mode": "hard", "seed": seed, "success": record["success"], "steps": record["steps"],
            "frames": [int(i) for i in picks]}
    path.with_suffix(".json").write_text(json.dumps(meta, indent=1))
    return path


def make_pool(bench: GridConfig, log: Callable[[str], None] = print) -> pathlib.Path:
    n = max(bench.demos)
    log(f"Easy demo pool: {n} episodes of each of {list(bench.tasks)} -> {bench.pool_dir}")
    return bench.suite.make_demos(pathlib.Path(bench.pool_dir), tuple(bench.tasks), n, bench.pool_seed)


def run(bench: GridConfig, log: Callable[[str], None] = print, progress: bool = False) -> str:
    """The demo pool, then every selected cell not yet finished (training with a progress bar if `progress`),
    then the report. Returns the report text."""
    check_settings(bench)
    todo = [c for c in bench.selected_cells() if not (bench.cell_dir(*c) / CELL_FILE).is_file()]
    if any(m != BASE_METHOD for m, _ in todo):
        make_pool(bench, log)
    for method, regime in bench.selected_cells():
        t0 = time.perf_counter()
        run_cell(bench, method, regime, log, progress)
        log(f"cell {method}/{regime} finished ({time.perf_counter() - t0:.0f} s in this run)")
    return write_report(bench)


# --- the report, from the cell.json files ----------------------------------------------------------------


def load_cells(bench: GridConfig) -> dict[tuple[str, str], dict]:
    out = {}
    for method, regime in bench.cells():
        path = bench.cell_dir(method, regime) / CELL_FILE
        if path.is_file():
            out[(method, regime)] = json.loads(path.read_text())
    return out


def pooled(summary: list[dict], mode: str, tasks: tuple[str, ...] | None = None) -> dict | None:
    """The tasks' rows of one mode pooled: successes and episodes summed, the Wilson interval of the pool."""
    from priorvla_jax.sim.stats import wilson_interval

    rows = [r for r in summary if r["mode"] == mode and (tasks is None or r["task"] in tasks)]
    if not rows:
        return None
    k, n = sum(r["successes"] for r in rows), sum(r["n"] for r in rows)
    low, high = wilson_interval(k, n)
    return {"rate": k / n, "wilson_low": low, "wilson_high": high, "successes": k, "n": n}


def _cell_text(row: dict | None) -> str:
    if row is None:
        return "-"
    return f"{row['rate']:.0%} [{row['wilson_low']:.0%}, {row['wilson_high']:.0%}] ({row['successes']}/{row['n']})"


def _method_order(bench: GridConfig) -> list[str]:
    methods = [BASE_METHOD] if bench.include_base else []
    return methods + [m for m in bench.main_methods + bench.other_methods if m not in methods]


def report_table(bench: GridConfig, cells: dict[tuple[str, str], dict]) -> str:
    """Markdown, a row per finished cell (method x regime): the held-out tasks pooled in Easy and in Hard,
    then the base's tasks in Hard, each 'rate [Wilson 95%] (successes/n)'."""
    lines = ["| method | regime | demos per task | held-out Easy | held-out Hard | base tasks Hard |",
             "|---|---|---|---|---|---|"]
    for regime in ("none", *bench.regimes()):
        for method in _method_order(bench):
            rec = cells.get((method, regime))
            if rec is not None:
                lines.append(f"| {method} | {regime} | {rec['demos_per_task']} | "
                             f"{_cell_text(pooled(rec['heldout'], 'easy'))} | "
                             f"{_cell_text(pooled(rec['heldout'], 'hard'))} | "
                             f"{_cell_text(pooled(rec.get('base_tasks', []), 'hard'))} |")
    return "\n".join(lines)


def per_task_table(bench: GridConfig, cells: dict[tuple[str, str], dict]) -> str:
    """Markdown: successes/n per held-out task and mode (rows) for every finished cell (columns)."""
    keys = [k for k in cells]
    lines = ["| task | mode | " + " | ".join(f"{m}/{r}" for m, r in keys) + " |", "|---|---|" + "---|" * len(keys)]
    for task in bench.tasks:
        for mode in ("easy", "hard"):
            cols = []
            for key in keys:
                row = pooled(cells[key]["heldout"], mode, (task,))
                cols.append("-" if row is None else f"{row['successes']}/{row['n']}")
            lines.append(f"| {task} | {mode} | " + " | ".join(cols) + " |")
    return "\n".join(lines)


def write_report(bench: GridConfig, docs: str | pathlib.Path | None = None) -> str:
    """report.md (the tables and the CPU time per cell) and report.png (the held-out tasks' pooled rates
    with their intervals), from the cell.json files; with `docs`, the table also replaces the marked block."""
    out = pathlib.Path(bench.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cells = load_cells(bench)
    table = report_table(bench, cells)
    timing = ["| cell | demos per task | steps | train (s) | evaluation (s) |", "|---|---|---|---|---|"]
    for (method, regime), rec in cells.items():
        timing.append(f"| {method}/{regime} | {rec['demos_per_task']} | {rec['steps']} | {rec['train_s']} | "
                      f"{rec['eval_s']} |")
    text = (f"# Benchmark: {bench.benchmark}, held-out tasks {', '.join(bench.tasks)}\n\nSuccess rate [Wilson 95%] "
            f"(successes/episodes), pooled over the held-out tasks; Hard uses the held-out appearance pool; "
            f"evaluation seeds from {bench.eval_seed}.\n\n{table}\n\nPer held-out task:\n\n"
            f"{per_task_table(bench, cells)}\n\nCPU time per cell, in wall-clock seconds on the machine that ran it "
            f"(training: the sum of its logged steps' time over every resumed segment; evaluation: the sum of "
            f"its episodes' time):\n\n" + "\n".join(timing) + "\n")
    (out / REPORT_FILE).write_text(text)
    bars = []
    for (method, regime), rec in cells.items():
        for mode in ("easy", "hard"):
            row = pooled(rec["heldout"], mode)
            if row is not None:
                label = method + ("" if regime == "none" else f" {regime}")
                bars.append({**row, "task": label, "mode": mode})
    if bars:
        plot_success_rates(bars, out / REPORT_PLOT, title=f"{bench.benchmark} held-out tasks: success rate "
                                                          f"(95% Wilson interval)")
    if docs is not None:
        replace_marked_block(pathlib.Path(docs), table)
    return text


def replace_marked_block(path: pathlib.Path, table: str) -> None:
    """Replaces the text between TABLE_BEGIN and TABLE_END in `path` (both markers must be there)."""
    text = path.read_text()
    if TABLE_BEGIN not in text or TABLE_END not in text:
        raise SettingError(f"{path} has no '{TABLE_BEGIN}' ... '{TABLE_END}' block to replace")
    head, rest = text.split(TABLE_BEGIN, 1)
    _, tail = rest.split(TABLE_END, 1)
    path.write_text(f"{head}{TABLE_BEGIN}\n{table}\n{TABLE_END}{tail}")


# Fields that do not change a cell's numbers: the selection, the folders (they may move) and whether videos are
# written (they may be turned on for the cells still to run).
UNRECORDED = ("only", "out_dir", "pool_dir", "save_videos", "num_envs")


def check_settings(bench: GridConfig) -> None:
    """Records the grid's settings in out_dir; refuses an out_dir whose cells were made with other ones
    (UNRECORDED aside)."""
    path = pathlib.Path(bench.out_dir) / SETTINGS_FILE
    if not path.is_file() and (old := path.with_name(OLD_SETTINGS_FILE)).is_file():
        path = old  # a folder made before the rename resumes on its own settings file (kept, not rewritten)
    settings = {k: v for k, v in dataclasses.asdict(bench).items() if k not in UNRECORDED}
    settings = json.loads(json.dumps(settings))  # tuples -> lists, as they are read back
    if path.is_file():
        recorded = {k: v for k, v in json.loads(path.read_text()).items() if k not in UNRECORDED}
        if recorded != settings:
            changed = sorted(k for k in settings.keys() | recorded.keys() if settings.get(k) != recorded.get(k))
            raise SettingError(f"{bench.out_dir} holds a grid run with other settings ({path}: {changed} "
                             f"differ); use another out_dir or delete it")
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(settings, indent=1))
