"""The grid's runner end to end on a 1-demo, 2-step, 1-episode Meta-World grid: cells written, a rerun does
nothing, the tables rendered from the evaluation logs, the filmstrip; its guards (seed overlap, changed
settings, unknown cells, a base task as a held-out one; a folder made before the settings file's rename); the
regimes' demo subsets; the ALOHA grid's configs; the committed grid."""

from __future__ import annotations

import dataclasses
import json
import pathlib

import numpy as np
import pytest

from priorvla_jax import grid as bm
from priorvla_jax import paths

HELDOUT = ("door-lock",)
BASE_TASKS = ("drawer-close", "door-open")


def _tiny_grid(out_dir: pathlib.Path) -> bm.GridConfig:
    return bm.GridConfig(
        benchmark="metaworld", out_dir=str(out_dir), tasks=HELDOUT, demos=(1,), steps=(2,), other_demos=(),
        main_methods=("priorvla",), other_methods=(), main_eval_episodes=1, other_eval_episodes=1,
        base_tasks=BASE_TASKS, base_task_episodes=2, max_steps=20,
    )


def _logged(eval_dir: pathlib.Path, task: str, mode: str) -> tuple[int, int]:
    """(successes, episodes) read straight from an evaluation's episode log."""
    rows = [json.loads(line) for line in (eval_dir / "episodes.jsonl").read_text().splitlines()]
    rows = [r for r in rows if r["task"] == task and r["mode"] == mode]
    return sum(bool(r["success"]) for r in rows), len(rows)


def _row(report: str, method: str, regime: str) -> list[str]:
    line = next(line for line in report.splitlines() if line.startswith(f"| {method} | {regime} |"))
    return [c.strip() for c in line.strip("|").split("|")]


def test_train_seconds_counts_every_segment_of_a_resumed_run_once(tmp_path):
    """A run logged every 50 steps, killed after step 150 (its last checkpoint at 100), resumed in another
    process: steps 150 and 200 are logged again; each interval counts once, at its last measurement."""
    rows = [(50, 2.0), (100, 2.0), (150, 0.5), (150, 1.0), (200, 4.0)]
    metrics = tmp_path / "metrics.jsonl"
    metrics.write_text("".join(json.dumps({"step": s, "loss": 0.1, "steps_per_s": r}) + "\n" for s, r in rows))
    assert bm.train_seconds(tmp_path, 200) == pytest.approx(25 + 25 + 50 + 12.5)
    metrics.write_text(json.dumps({"step": 50, "loss": 0.1}) + "\n")
    with pytest.raises(ValueError, match=r"metrics.jsonl:1: .*steps_per_s"):
        bm.train_seconds(tmp_path, 200)


def test_grid_end_to_end_and_resume(tmp_path):
    bench = _tiny_grid(tmp_path / "bench")
    base_k = json.loads((bench.base_path / "made.json").read_text())["evaluation"]["execute_steps"]
    messages: list[str] = []
    report = bm.run(bench, log=messages.append)

    assert any(m.startswith("training priorvla_mw (fewshot1, 1 demos per task) for 2 steps") for m in messages)
    run_dir = tmp_path / "bench" / "checkpoints" / "priorvla_mw" / "fewshot1"
    assert (run_dir / "2" / "params").is_dir()
    assert json.loads((run_dir / "episodes.json").read_text())["episodes"] == [0]  # the pool's one demo
    cells = bm.load_cells(bench)
    assert set(cells) == {("base", "none"), ("priorvla", "fewshot1")}
    for (method, regime), rec in cells.items():
        cell = bench.cell_dir(method, regime)
        row = _row(report, method, regime)
        for mode, col in (("easy", 3), ("hard", 4)):
            k, n = _logged(cell / "heldout", HELDOUT[0], mode)
            assert n == 1 and row[col].endswith(f"({k}/1)"), row
        k = sum(_logged(cell / "base_tasks", t, "hard")[0] for t in BASE_TASKS)
        assert row[5].endswith(f"({k}/2)"), row  # the base tasks, pooled: 1 seed of each
        # The user's cap; the base's k (its made.json's, chosen on validation seeds).
        assert rec["evaluation"] == {"execute_steps": base_k, "max_steps": 20, "height": 112, "width": 112}
    assert rec["steps"] == 2 and rec["demos_per_task"] == 1 and rec["train_s"] > 0
    # Machine-independent checkpoint fields; eval_s is the episodes' own time, read here from the logs.
    assert rec["checkpoint"] == "checkpoints/priorvla_mw/fewshot1/2"
    assert cells[("base", "none")]["checkpoint"] == bench.base_dir
    for (method, regime), r in cells.items():
        walls = [json.loads(line)["wall_s"] for what in ("heldout", "base_tasks")
                 for line in (bench.cell_dir(method, regime) / what / "episodes.jsonl").read_text().splitlines()]
        assert len(walls) == 4 and r["eval_s"] == pytest.approx(sum(walls), abs=0.06)
    assert (tmp_path / "bench" / bm.REPORT_PLOT).is_file()
    # The headline method's filmstrip: FILMSTRIP_FRAMES frames of a Hard episode side by side, not blank.
    strip_path = bench.cell_dir("priorvla", "fewshot1") / bm.FILMSTRIP_FILE
    from PIL import Image

    strip = np.asarray(Image.open(strip_path))
    h, w = bm.FILMSTRIP_SIZE
    meta = json.loads(strip_path.with_suffix(".json").read_text())
    assert strip.shape == (h, w * len(meta["frames"]), 3) and len(meta["frames"]) == bm.FILMSTRIP_FRAMES
    assert meta["mode"] == "hard" and meta["frames"][-1] == meta["steps"] and strip.std() > 10
    assert not (bench.cell_dir("base", "none") / bm.FILMSTRIP_FILE).exists()

    stamps = {p: p.stat().st_mtime_ns for p in (tmp_path / "bench").rglob("*") if p.is_file()
              and p.name != bm.REPORT_FILE and p.name != bm.REPORT_PLOT}
    messages.clear()
    assert bm.run(bench, log=messages.append) == report
    assert not [m for m in messages if m.startswith(("training", "evaluating", "Easy demo pool"))], messages
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps

    docs = tmp_path / "grid.md"
    docs.write_text(f"intro\n{bm.TABLE_BEGIN}\nold table\n{bm.TABLE_END}\nafter\n")
    bm.write_report(bench, docs=docs)
    text = docs.read_text()
    assert "old table" not in text and text.startswith("intro\n") and text.endswith("after\n")
    assert bm.report_table(bench, cells) in text

    with pytest.raises(ValueError, match=r"other settings .*\['steps'\] differ"):
        bm.run(dataclasses.replace(bench, steps=(3,)))
    # Videos do not change a cell's numbers: turning them on for the cells still to run is not refused.
    bm.check_settings(dataclasses.replace(bench, save_videos=not bench.save_videos))


def test_a_grid_folder_made_before_the_rename_resumes_on_its_benchmark_json(tmp_path):
    """Its settings file is the old benchmark.json: read (and kept) when grid.json is absent."""
    bench = _tiny_grid(tmp_path)
    bm.check_settings(bench)
    (tmp_path / bm.SETTINGS_FILE).rename(tmp_path / bm.OLD_SETTINGS_FILE)
    bm.check_settings(bench)
    assert sorted(p.name for p in tmp_path.iterdir()) == [bm.OLD_SETTINGS_FILE]
    with pytest.raises(ValueError, match=r"benchmark\.json: \['steps'\] differ"):
        bm.check_settings(dataclasses.replace(bench, steps=(3,)))


def test_grid_guards():
    with pytest.raises(ValueError, match="overlap the evaluation seeds"):
        bm.GridConfig(pool_seed=10_010)
    with pytest.raises(ValueError, match="unknown cells"):
        bm.GridConfig(only=("priorvla/large",))
    with pytest.raises(ValueError, match="base's own pretraining tasks"):
        bm.GridConfig(tasks=("drawer-open",))
    with pytest.raises(ValueError, match="unknown metaworld tasks"):
        bm.GridConfig(tasks=("door-lock-v3",))
    with pytest.raises(ValueError, match="ascending"):
        bm.GridConfig(demos=(10, 5), steps=(1, 1))
    with pytest.raises(ValueError, match="give steps too"):
        bm.GridConfig(demos=(5, 50))
    with pytest.raises(ValueError, match="not model variants"):
        bm.GridConfig(main_methods=("priorvla_mw",))
    with pytest.raises(ValueError, match="other_demos .7. are not regimes"):
        bm.GridConfig(other_demos=(7,))
    with pytest.raises(ValueError, match="unknown benchmark"):
        bm.GridConfig(benchmark="robotwin")


def test_metaworld_grid_defaults():
    """The issue's grid: the 5 ML45 test tasks, 5 / 10 / 50 demos, headline cells 100 episodes per mode, the
    others 50, every method from the shipped base with the same steps within a regime."""
    from priorvla_jax.sim.metaworld import tasks

    grid = bm.GridConfig()
    assert grid.tasks == tasks.ml45_split()["test"] and not set(grid.tasks) & set(tasks.BASE_TASKS)
    assert grid.regimes() == ("fewshot5", "fewshot10", "standard")
    assert ("pi05_lora", "fewshot10") in grid.cells() and ("pi05_lora", "fewshot5") not in grid.cells()
    assert [r for m, r in grid.cells() if m == "priorvla"] == ["fewshot5", "fewshot10", "standard"]
    assert len(grid.eval_seeds("priorvla")) * len(grid.tasks) == 100
    assert len(grid.eval_seeds("pi05_lora")) * len(grid.tasks) == 50
    assert len(grid.base_task_seeds()) * len(grid.base_tasks) >= 50 and grid.base_tasks == tasks.BASE_TASKS
    for regime in grid.regimes():
        configs = [bm.train_config(grid, m, regime) for m in ("priorvla", "pi05_full", "priorvla_no_pe")]
        assert {c.num_train_steps for c in configs} == {grid.regime_steps(regime)}
        assert len({(c.optimizer.peak_lr, c.optimizer.warmup_steps, c.optimizer.decay_steps, c.loader.global_batch_size)
                    for c in configs}) == 1
        for c in configs:
            assert c.weights.path == str(paths.REPO_ROOT / "pretrained/pi05_mw_base/params")
            assert c.data.dataset.root == str(grid.pool_dir)
    per_task = {r: bm.train_config(grid, "priorvla", r).data.dataset.episodes_per_task for r in grid.regimes()}
    assert per_task == {"fewshot5": 5, "fewshot10": 10, "standard": None}  # standard: the whole pool of 50


def test_aloha_grid_configs():
    grid = bm.GridConfig(benchmark="aloha")
    assert grid.tasks == ("transfer_cube_mirrored",) and grid.regimes() == ("fewshot10", "standard")
    config = bm.train_config(grid, "pi05_full", "fewshot10")
    assert config.name == "pi05_full_sim" and config.data.dataset.episodes_per_task == 10
    assert config.weights.path == str(paths.REPO_ROOT / "pretrained/pi05_sim_base/params")
    assert grid.config_name("base") == "pi05_sim_base" and grid.out_dir == "grid_results/aloha"


def test_the_shipped_base_is_found_from_any_directory(tmp_path, monkeypatch):
    """Run from another directory, the runner's paths into the shipped base (its weights, its norm stats, the
    base cell's checkpoint) still point at it; the user's own paths (out_dir) stay relative to the cwd."""
    from priorvla_jax.serving import policy as policy_lib

    monkeypatch.chdir(tmp_path)
    bench = _tiny_grid(pathlib.Path("bench"))
    config = bm.train_config(bench, "priorvla", "fewshot1")
    assert pathlib.Path(config.weights.path).is_dir(), config.weights.path
    assert (pathlib.Path(config.data.base_checkpoint_dir) / "assets").is_dir(), config.data.base_checkpoint_dir
    assert config.data.dataset.root == "bench/data/easy"

    class Loaded(Exception):
        pass

    def from_checkpoint(cls, config_name, checkpoint, **kw):
        raise Loaded(config_name, pathlib.Path(checkpoint))

    monkeypatch.setattr(policy_lib.Policy, "from_checkpoint", classmethod(from_checkpoint))
    with pytest.raises(Loaded) as loaded:
        bm.run_cell(bench, bm.BASE_METHOD, "none", log=lambda _: None)
    config_name, checkpoint = loaded.value.args
    assert config_name == "pi05_mw_base" and (checkpoint / "params").is_dir(), checkpoint


def test_committed_metaworld_cells_belong_to_this_grid():
    """The committed grid (grid_results/metaworld) was made with the code's settings (a changed default, e.g. the
    regimes' steps, needs its cells rerun), each cell file is a cell of it with its episode counts, and the
    table in docs/grid.md is the one those files render."""
    out = paths.REPO_ROOT / "grid_results" / "metaworld"
    bench = bm.GridConfig(out_dir=str(out))
    assert (out / bm.SETTINGS_FILE).is_file(), f"{out / bm.SETTINGS_FILE} is missing"
    bm.check_settings(bench)
    files = sorted(out.glob(f"cells/*/*/{bm.CELL_FILE}"))
    assert files, f"no {bm.CELL_FILE} under {out / 'cells'}"
    cells = bm.load_cells(bench)
    assert len(cells) == len(files), f"cell files outside the grid: {[str(f) for f in files]}"
    for (method, regime), rec in cells.items():
        assert (rec["method"], rec["regime"], rec["config"]) == (method, regime, bench.config_name(method))
        if method != bm.BASE_METHOD:
            assert rec["steps"] == bench.regime_steps(regime) and rec["demos_per_task"] == bench.regime_demos(regime)
        for mode in ("easy", "hard"):
            rows = [r for r in rec["heldout"] if r["mode"] == mode]
            assert sorted(r["task"] for r in rows) == sorted(bench.tasks)
            assert {r["n"] for r in rows} == {len(bench.eval_seeds(method))}, (method, regime, mode)
        assert sum(r["n"] for r in rec["base_tasks"]) == len(bench.base_task_seeds()) * len(bench.base_tasks)
    docs = (paths.REPO_ROOT / "docs" / "grid.md").read_text()
    block = docs.split(bm.TABLE_BEGIN, 1)[1].split(bm.TABLE_END, 1)[0].strip()
    assert block == bm.report_table(bench, cells), "docs/grid.md's table is stale: rerun --report-only --docs"
