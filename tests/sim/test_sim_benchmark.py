"""The benchmark runner end to end on a 1-demo, 2-step, 1-episode grid: cells written, a rerun does nothing,
the table rendered from the evaluation logs; and its guards (seed overlap, changed settings, unknown cells)."""

from __future__ import annotations

import dataclasses
import json
import pathlib

import pytest

from priorvla_jax import paths
from priorvla_jax.sim import benchmark as bm


def _tiny_grid(out_dir: pathlib.Path) -> bm.BenchmarkConfig:
    return bm.BenchmarkConfig(
        out_dir=str(out_dir), pool_episodes=1, fewshot_episodes=1, regimes=("fewshot",),
        main_methods=("priorvla_sim",), fewshot_methods=(), steps=2, main_eval_episodes=1, other_eval_episodes=1,
        base_task_episodes=1, max_steps=30,
    )


def _logged(eval_dir: pathlib.Path, task: str, mode: str) -> tuple[int, int]:
    """(successes, episodes) read straight from an evaluation's episode log."""
    rows = [json.loads(line) for line in (eval_dir / "episodes.jsonl").read_text().splitlines()]
    rows = [r for r in rows if r["task"] == task and r["mode"] == mode]
    return sum(bool(r["success"]) for r in rows), len(rows)


def test_grid_end_to_end_and_resume(tmp_path):
    bench = _tiny_grid(tmp_path / "bench")
    messages: list[str] = []
    report = bm.run(bench, log=messages.append)

    assert any(m.startswith("training priorvla_sim (fewshot, 1 demos) for 2 steps") for m in messages)
    run_dir = tmp_path / "bench" / "checkpoints" / "priorvla_sim" / "fewshot"
    assert (run_dir / "2" / "params").is_dir()
    assert json.loads((run_dir / "episodes.json").read_text())["episodes"] == [0]  # the 1-demo subset
    cells = bm.load_cells(bench)
    assert set(cells) == {("base", "none"), ("priorvla_sim", "fewshot")}
    for (method, regime), rec in cells.items():
        cell = bench.cell_dir(method, regime)
        for mode in ("easy", "hard"):
            k, n = _logged(cell / "downstream", bench.task, mode)
            assert n == 1
            assert f"({k}/{n})" in bm._cell_text(bm._row_of(rec["downstream"], bench.task, mode))
        k = sum(_logged(cell / "base_tasks", t, "hard")[0] for t in ("transfer_cube", "insertion"))
        row = next(line for line in report.splitlines() if line.startswith(f"| {method} |"))
        assert [c.strip() for c in row.strip("|").split("|")][3].endswith(f"({k}/2)")  # the base tasks, pooled
    assert rec["steps"] == 2 and rec["demos"] == 1 and rec["train_s"] > 0
    assert (tmp_path / "bench" / bm.REPORT_PLOT).is_file()

    stamps = {p: p.stat().st_mtime_ns for p in (tmp_path / "bench").rglob("*") if p.is_file()
              and p.name != bm.REPORT_FILE and p.name != bm.REPORT_PLOT}
    messages.clear()
    assert bm.run(bench, log=messages.append) == report
    assert not [m for m in messages if m.startswith(("training", "evaluating"))], messages
    assert {p: p.stat().st_mtime_ns for p in stamps} == stamps

    docs = tmp_path / "benchmark.md"
    docs.write_text(f"intro\n{bm.TABLE_BEGIN}\nold table\n{bm.TABLE_END}\nafter\n")
    bm.write_report(bench, docs=docs)
    text = docs.read_text()
    assert "old table" not in text and text.startswith("intro\n") and text.endswith("after\n")
    assert bm.report_table(bench, cells) in text

    with pytest.raises(ValueError, match="other settings"):
        bm.run(dataclasses.replace(bench, steps=3))


def test_grid_guards(tmp_path):
    with pytest.raises(ValueError, match="overlap the evaluation seeds"):
        bm.BenchmarkConfig(pool_seed=10_020)
    with pytest.raises(ValueError, match="unknown cells"):
        bm.BenchmarkConfig(only=("priorvla_sim/large",))
    with pytest.raises(ValueError, match="not a downstream task"):
        bm.BenchmarkConfig(task="transfer_cube")
    grid = bm.BenchmarkConfig()
    assert ("pi05_lora_sim", "fewshot") in grid.cells() and ("pi05_lora_sim", "standard") not in grid.cells()
    assert grid.eval_episodes("priorvla_sim") == 100 and grid.eval_episodes("pi05_lora_sim") == 50
    config = bm.train_config(grid, "pi05_full_sim", "fewshot")
    assert config.data.dataset.num_episodes == 10 and config.data.dataset.root == str(grid.pool_dir)
    assert config.optimizer.decay_steps == grid.steps == config.num_train_steps
    assert config.weights.path == str(paths.REPO_ROOT / "pretrained/pi05_sim_base/params")
    assert bm.train_config(grid, "pi05_full_sim", "standard").data.dataset.num_episodes == 50


def test_the_shipped_base_is_found_from_any_directory(tmp_path, monkeypatch):
    """Run from another directory, the runner's paths into the shipped base (its weights, its norm stats, the
    base cell's checkpoint) still point at it; the user's own paths (out_dir) stay relative to the cwd."""
    from priorvla_jax.serving import policy as policy_lib

    monkeypatch.chdir(tmp_path)
    bench = _tiny_grid(pathlib.Path("bench"))
    config = bm.train_config(bench, "priorvla_sim", "fewshot")
    assert pathlib.Path(config.weights.path).is_dir(), config.weights.path
    assert (pathlib.Path(config.data.base_checkpoint_dir) / "assets").is_dir(), config.data.base_checkpoint_dir
    assert config.data.dataset.root == "bench/data/transfer_cube_mirrored_easy"

    class Loaded(Exception):
        pass

    def from_checkpoint(cls, config_name, checkpoint, **kw):
        raise Loaded(config_name, pathlib.Path(checkpoint))

    monkeypatch.setattr(policy_lib.Policy, "from_checkpoint", classmethod(from_checkpoint))
    with pytest.raises(Loaded) as loaded:
        bm.run_cell(bench, bm.BASE_METHOD, "none", log=lambda _: None)
    config_name, checkpoint = loaded.value.args
    assert config_name == bm.BASE_CONFIG and (checkpoint / "params").is_dir(), checkpoint
