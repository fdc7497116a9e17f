"""The paper's comparison at CPU scale: adapt the shipped sim base to a task it never saw, from Easy demos
only, with PriorVLA, pi0.5 full fine-tuning and (few-shot) the ablations; evaluate every policy in Easy and
in Hard (held-out appearance pool), and on the base's own tasks in Hard (how much of the prior survives).

A grid of cells: (method, regime) for regime "fewshot" (10 demos) and "standard" (50), every method from
the same base, the same demo pool (the regimes are seeded subsets of it), the same step budget. The row
"base" is the shipped base itself, not adapted. Everything runs in this process: training with the
trainer, evaluation through `Policy.infer` (the requests and replies the websocket would carry).

Layout of `out_dir` (every step resumes: a finished cell is skipped, a half-trained run continues, an
evaluation reruns only the episodes it has not logged):

    data/<task>_easy/                     the Easy demo pool (LeRobot v3.0), seeds pool_seed, pool_seed + 1, ...
    checkpoints/<config>/<regime>/         the training runs
    cells/<method>/<regime>/downstream/    sim/evaluate.py's folder: the new task, Easy and Hard
    cells/<method>/<regime>/base_tasks/    the base's tasks in Hard
    cells/<method>/<regime>/cell.json      written when the cell is finished: settings, timings, summaries
    report.md, report.png                  the table and the plot, rendered from the cell.json files
"""

from __future__ import annotations

from collections.abc import Callable
import dataclasses
import json
import pathlib
import time

from priorvla_jax import paths
from priorvla_jax.sim import env as env_lib
from priorvla_jax.sim import scenes
from priorvla_jax.sim.media import plot_success_rates

BASE_METHOD = "base"  # the row of the shipped base, not adapted
BASE_CONFIG = "pi05_sim_base"
REGIMES = ("fewshot", "standard")
CELL_FILE = "cell.json"
SETTINGS_FILE = "benchmark.json"
REPORT_FILE = "report.md"
REPORT_PLOT = "report.png"
TABLE_BEGIN, TABLE_END = "<!-- benchmark table: begin -->", "<!-- benchmark table: end -->"


@dataclasses.dataclass(frozen=True)
class BenchmarkConfig:
    """The grid. Defaults: issue 13's (100 evaluation episodes for the two main methods, 50 for the rest).

    Attributes:
        out_dir: where the demos, runs, evaluations and the report go.
        task: the downstream task (one the base never saw).
        pool_episodes: Easy demos in the pool (the standard regime uses all of them).
        pool_seed: first seed of the pool; apart from the base's demos, the validation seeds (5000+) and the
            evaluation seeds (eval_seed+).
        fewshot_episodes: demos of the few-shot regime (a seeded subset of the pool).
        regimes: which regimes to run ("fewshot", "standard").
        main_methods: configs run in every regime.
        fewshot_methods: configs run in the few-shot regime only.
        include_base: also evaluate the shipped base itself (row "base").
        steps: training steps of every method (the learning-rate schedule decays over them).
        main_eval_episodes: evaluation episodes per mode for the main methods (and the base).
        other_eval_episodes: evaluation episodes per mode for the few-shot-only methods.
        base_task_episodes: Hard episodes per base task for every policy.
        eval_seed: first evaluation seed.
        execute_steps: actions executed per query (the sim's k, chosen on train-pool validation seeds).
        max_steps: episode cap.
        base_dir: the base (params/ and assets/); a path into the shipped folders (the default) is found
            from any directory (`base_path`), another one is relative to the current directory.
        only: run just these cells, "<method>/<regime>" (the base: "base/none"); () runs the grid.
    """

    out_dir: str = "benchmarks/sim"
    task: str = "transfer_cube_mirrored"
    pool_episodes: int = 50
    pool_seed: int = 20_000
    fewshot_episodes: int = 10
    regimes: tuple[str, ...] = REGIMES
    main_methods: tuple[str, ...] = ("priorvla_sim", "pi05_full_sim")
    fewshot_methods: tuple[str, ...] = (
        "pi05_lora_sim",
        "priorvla_no_pe_sim",
        "priorvla_frozen_vit_sim",
        "priorvla_random_pe_sim",
        "priorvla_trainable_pe_sim",
    )
    include_base: bool = True
    steps: int = 600
    main_eval_episodes: int = 100
    other_eval_episodes: int = 50
    base_task_episodes: int = 50
    eval_seed: int = 10_000
    execute_steps: int = 25
    max_steps: int = env_lib.MAX_STEPS
    base_dir: str = "pretrained/pi05_sim_base"
    only: tuple[str, ...] = ()

    def __post_init__(self):
        if self.task not in scenes.DOWNSTREAM_TASKS:
            raise ValueError(f"task {self.task!r} is not a downstream task; choose from {scenes.DOWNSTREAM_TASKS}")
        bad = [r for r in self.regimes if r not in REGIMES]
        if bad or not self.regimes:
            raise ValueError(f"regimes must be among {REGIMES}, got {self.regimes}")
        if not 1 <= self.fewshot_episodes <= self.pool_episodes:
            raise ValueError(f"fewshot_episodes must be in [1, pool_episodes={self.pool_episodes}], got "
                             f"{self.fewshot_episodes}")
        eval_end = self.eval_seed + max(self.main_eval_episodes, self.other_eval_episodes, self.base_task_episodes)
        if self.pool_seed < eval_end and self.eval_seed < self.pool_seed + self.pool_episodes * 4:
            raise ValueError(f"the demo pool's seeds (from {self.pool_seed}) may overlap the evaluation seeds "
                             f"[{self.eval_seed}, {eval_end})")
        known = {f"{m}/{r}" for m, r in self.cells()}
        unknown = [c for c in self.only if c not in known]
        if unknown:
            raise ValueError(f"unknown cells {unknown}; the grid has {sorted(known)}")

    def cells(self) -> list[tuple[str, str]]:
        """(method, regime) in run order; the base's cell has regime "none"."""
        out = [(BASE_METHOD, "none")] if self.include_base else []
        for regime in self.regimes:
            methods = self.main_methods + (self.fewshot_methods if regime == "fewshot" else ())
            out += [(m, regime) for m in methods]
        return out

    def selected_cells(self) -> list[tuple[str, str]]:
        return [c for c in self.cells() if not self.only or f"{c[0]}/{c[1]}" in self.only]

    def regime_episodes(self, regime: str) -> int:
        return self.fewshot_episodes if regime == "fewshot" else self.pool_episodes

    def eval_episodes(self, method: str) -> int:
        main = method in self.main_methods or method == BASE_METHOD
        return self.main_eval_episodes if main else self.other_eval_episodes

    @property
    def base_path(self) -> pathlib.Path:
        """The base's folder as the runner opens it (the shipped base from the repository, whatever the cwd)."""
        return pathlib.Path(paths.shipped(self.base_dir))

    @property
    def pool_dir(self) -> pathlib.Path:
        return pathlib.Path(self.out_dir) / "data" / f"{self.task}_easy"

    def cell_dir(self, method: str, regime: str) -> pathlib.Path:
        return pathlib.Path(self.out_dir) / "cells" / method / regime


def train_config(bench: BenchmarkConfig, method: str, regime: str):
    """The method's registered `<variant>_sim` config on the regime's subset of the pool, for `steps` steps."""
    from priorvla_jax.data.lerobot_source import DatasetSpec
    from priorvla_jax.training import config as config_lib

    c = config_lib.get_config(method)
    steps = bench.steps
    optimizer = dataclasses.replace(
        c.optimizer, decay_steps=steps, warmup_steps=min(c.optimizer.warmup_steps, max(1, steps // 10))
    )
    dataset = DatasetSpec(root=str(bench.pool_dir), num_episodes=bench.regime_episodes(regime), episode_seed=0)
    return dataclasses.replace(
        c,
        exp_name=regime,
        checkpoint_dir=str(pathlib.Path(bench.out_dir) / "checkpoints"),
        num_train_steps=steps,
        optimizer=optimizer,
        data=dataclasses.replace(c.data, dataset=dataset, base_checkpoint_dir=str(bench.base_path)),
        weights=dataclasses.replace(c.weights, path=str(bench.base_path / "params")),
    )


def _trained_checkpoint(bench: BenchmarkConfig, method: str, regime: str, log) -> tuple[pathlib.Path, float]:
    from priorvla_jax.training import checkpoints
    from priorvla_jax.training.trainer import train

    config = train_config(bench, method, regime)
    exp = checkpoints.experiment_dir(config.checkpoint_dir, config.name, config.exp_name)
    t0 = time.perf_counter()
    done = checkpoints.saved_steps(exp)
    if not done or done[-1] < config.num_train_steps:
        log(f"training {method} ({regime}, {bench.regime_episodes(regime)} demos) for {config.num_train_steps} steps")
        train(config, resume=bool(done), progress=False)
    return exp / str(config.num_train_steps), time.perf_counter() - t0


def _evaluations(bench: BenchmarkConfig, method: str, cell: pathlib.Path):
    from priorvla_jax.sim.evaluate import EvalConfig

    h, w = bench_image_size()
    common = dict(execute_steps=bench.execute_steps, max_steps=bench.max_steps, height=h, width=w, hard_pool="eval")
    n = bench.eval_episodes(method)
    return {
        "downstream": EvalConfig(out_dir=str(cell / "downstream"), tasks=(bench.task,), modes=("easy", "hard"),
                                 seeds=tuple(range(bench.eval_seed, bench.eval_seed + n)), **common),
        "base_tasks": EvalConfig(out_dir=str(cell / "base_tasks"), tasks=scenes.BASE_TASKS, modes=("hard",),
                                 seeds=tuple(range(bench.eval_seed, bench.eval_seed + bench.base_task_episodes)),
                                 **common),
    }


def bench_image_size() -> tuple[int, int]:
    from priorvla_jax.training import config as config_lib

    return config_lib.SIM_DEMO_SIZE


def run_cell(bench: BenchmarkConfig, method: str, regime: str, log: Callable[[str], None] = print) -> dict:
    """Trains (unless the base) and evaluates one cell; writes and returns its cell.json record."""
    from priorvla_jax.serving.policy import Policy
    from priorvla_jax.sim.evaluate import evaluate

    cell = bench.cell_dir(method, regime)
    if (cell / CELL_FILE).is_file():
        return json.loads((cell / CELL_FILE).read_text())
    if method == BASE_METHOD:
        config_name, checkpoint, train_s = BASE_CONFIG, bench.base_path, 0.0
    else:
        config_name = method
        checkpoint, train_s = _trained_checkpoint(bench, method, regime, log)
    t0 = time.perf_counter()
    policy = Policy.from_checkpoint(config_name, checkpoint, param_dtype="float32")
    summaries = {}
    for what, eval_config in _evaluations(bench, method, cell).items():
        log(f"evaluating {method}/{regime}: {what} ({len(eval_config.episodes())} episodes)")
        results = evaluate(eval_config, log=lambda _: None, infer=policy.infer, metadata=policy.metadata)
        summaries[what] = results["summary"]
    record = {
        "method": method,
        "regime": regime,
        "config": config_name,
        "checkpoint": str(checkpoint),
        "demos": 0 if method == BASE_METHOD else bench.regime_episodes(regime),
        "steps": 0 if method == BASE_METHOD else bench.steps,
        "train_s": round(train_s, 1),
        "eval_s": round(time.perf_counter() - t0, 1),
        **summaries,
    }
    cell.mkdir(parents=True, exist_ok=True)
    tmp = cell / (CELL_FILE + ".tmp")
    tmp.write_text(json.dumps(record, indent=1))
    tmp.replace(cell / CELL_FILE)
    return record


def make_pool(bench: BenchmarkConfig, log: Callable[[str], None] = print) -> pathlib.Path:
    from priorvla_jax.sim import demos

    h, w = bench_image_size()
    log(f"Easy demo pool: {bench.pool_episodes} episodes of {bench.task} -> {bench.pool_dir}")
    return demos.generate(bench.pool_dir, tasks=(bench.task,), mode="easy", num_episodes=bench.pool_episodes,
                          start_seed=bench.pool_seed, height=h, width=w, workers=2, progress=False)


def run(bench: BenchmarkConfig, log: Callable[[str], None] = print) -> str:
    """The demo pool, then every selected cell not yet finished, then the report. Returns the report text."""
    check_settings(bench)
    if any(m != BASE_METHOD for m, _ in bench.selected_cells()):
        make_pool(bench, log)
    for method, regime in bench.selected_cells():
        t0 = time.perf_counter()
        run_cell(bench, method, regime, log)
        log(f"cell {method}/{regime} finished ({time.perf_counter() - t0:.0f} s in this run)")
    return write_report(bench)


# --- the report, from the cell.json files ----------------------------------------------------------------


def load_cells(bench: BenchmarkConfig) -> dict[tuple[str, str], dict]:
    out = {}
    for method, regime in bench.cells():
        path = bench.cell_dir(method, regime) / CELL_FILE
        if path.is_file():
            out[(method, regime)] = json.loads(path.read_text())
    return out


def _row_of(summary: list[dict], task: str, mode: str) -> dict | None:
    return next((r for r in summary if r["task"] == task and r["mode"] == mode), None)


def _cell_text(row: dict | None) -> str:
    if row is None:
        return "-"
    return f"{row['rate']:.0%} [{row['wilson_low']:.0%}, {row['wilson_high']:.0%}] ({row['successes']}/{row['n']})"


def _base_tasks_row(summary: list[dict]) -> dict | None:
    """The base tasks pooled: successes and episodes summed over the tasks, Wilson interval of the pool."""
    from priorvla_jax.sim.stats import wilson_interval

    rows = [r for r in summary if r["mode"] == "hard"]
    if not rows:
        return None
    k, n = sum(r["successes"] for r in rows), sum(r["n"] for r in rows)
    low, high = wilson_interval(k, n)
    return {"rate": k / n, "wilson_low": low, "wilson_high": high, "successes": k, "n": n}


def report_table(bench: BenchmarkConfig, cells: dict[tuple[str, str], dict]) -> str:
    """Markdown: rows methods; columns Easy / Hard of the new task per regime, then the base tasks in Hard
    (pooled over both tasks), each 'rate [Wilson 95%] (successes/n)'."""
    regimes = [r for r in REGIMES if r in bench.regimes]
    header = ["method"]
    for regime in regimes:
        header += [f"{regime} Easy", f"{regime} Hard", f"{regime} base tasks Hard"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    methods = [BASE_METHOD] if bench.include_base else []
    methods += [m for m in bench.main_methods + bench.fewshot_methods if m not in methods]
    for method in methods:
        cols = [method]
        for regime in regimes:
            rec = cells.get((BASE_METHOD, "none") if method == BASE_METHOD else (method, regime))
            if rec is None:
                cols += ["-", "-", "-"]
                continue
            cols += [_cell_text(_row_of(rec["downstream"], bench.task, "easy")),
                     _cell_text(_row_of(rec["downstream"], bench.task, "hard")),
                     _cell_text(_base_tasks_row(rec["base_tasks"]))]
        if any(c != "-" for c in cols[1:]):
            lines.append("| " + " | ".join(cols) + " |")
    return "\n".join(lines)


def write_report(bench: BenchmarkConfig, docs: str | pathlib.Path | None = None) -> str:
    """report.md (the table and the CPU time per cell) and report.png (the new task's rates with their
    intervals), from the cell.json files; with `docs`, the table also replaces the marked block there."""
    out = pathlib.Path(bench.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cells = load_cells(bench)
    table = report_table(bench, cells)
    timing = ["| cell | demos | steps | train (s) | evaluation (s) |", "|---|---|---|---|---|"]
    for (method, regime), rec in cells.items():
        timing.append(f"| {method}/{regime} | {rec['demos']} | {rec['steps']} | {rec['train_s']} | {rec['eval_s']} |")
    text = (f"# Sim benchmark: {bench.task}\n\nSuccess rate [Wilson 95%] (successes/episodes); Hard uses the "
            f"held-out appearance pool; evaluation seeds from {bench.eval_seed}.\n\n{table}\n\n"
            f"CPU time per cell:\n\n" + "\n".join(timing) + "\n")
    (out / REPORT_FILE).write_text(text)
    bars = []
    for (method, regime), rec in cells.items():
        for mode in ("easy", "hard"):
            row = _row_of(rec["downstream"], bench.task, mode)
            if row is not None:
                bars.append({**row, "task": method.removesuffix("_sim") + ("" if regime == "none" else f" {regime}")})
    if bars:
        plot_success_rates(bars, out / REPORT_PLOT, title=f"{bench.task}: success rate (95% Wilson interval)")
    if docs is not None:
        replace_marked_block(pathlib.Path(docs), table)
    return text


def replace_marked_block(path: pathlib.Path, table: str) -> None:
    """Replaces the text between TABLE_BEGIN and TABLE_END in `path` (both markers must be there)."""
    text = path.read_text()
    if TABLE_BEGIN not in text or TABLE_END not in text:
        raise ValueError(f"{path} has no '{TABLE_BEGIN}' ... '{TABLE_END}' block to replace")
    head, rest = text.split(TABLE_BEGIN, 1)
    _, tail = rest.split(TABLE_END, 1)
    path.write_text(f"{head}{TABLE_BEGIN}\n{table}\n{TABLE_END}{tail}")


def check_settings(bench: BenchmarkConfig) -> None:
    """Records the grid's settings in out_dir; refuses an out_dir whose cells were made with other ones
    (`only` aside, it selects cells of the same grid)."""
    path = pathlib.Path(bench.out_dir) / SETTINGS_FILE
    settings = {k: v for k, v in dataclasses.asdict(bench).items() if k != "only"}
    settings = json.loads(json.dumps(settings))  # tuples -> lists, as they are read back
    if path.is_file():
        if json.loads(path.read_text()) != settings:
            raise ValueError(f"{bench.out_dir} holds a benchmark run with other settings ({path}); use another "
                             f"out_dir or delete it")
        return
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(settings, indent=1))
