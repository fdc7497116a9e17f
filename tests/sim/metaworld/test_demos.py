"""Meta-World demos: the first successful seeds per task and mode, staged, written as a LeRobot dataset that
holds the staged frames, and resumed without simulating again."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from priorvla_jax.data import demo_meta
from priorvla_jax.sim import demo_writer
from priorvla_jax.sim.metaworld import demos
from priorvla_jax.sim.metaworld import env as env_lib


def test_demos_are_written_read_back_and_resume(tmp_path, assert_dataset_holds):
    root = tmp_path / "mw"
    kw = dict(tasks=("handle-press",), modes=("easy", "hard"), num_episodes=1, start_seed=3, height=24, width=32,
              noise=0.1, workers=1, repo_id="test/mw")
    demos.generate(root, **kw)
    staging = demo_writer.staging_dir(root)
    kept = json.loads((staging / "kept.json").read_text())
    assert set(kept) == {"handle-press_easy", "handle-press_hard"} and all(len(v) == 1 for v in kept.values())
    staged = [demo_writer.stage_path(staging, name, seeds[0]) for name, seeds in kept.items()]
    with np.load(staged[0]) as z:
        assert z["states"].shape[1] == 4 and z["actions"].shape[1] == 4 and z["image_corner"].shape[1:] == (3, 24, 32)
        assert bool(z["success"]) and str(z["prompt"]) == "Press a handle down."
    assert_dataset_holds(root, staged, ("corner",), "test/mw")
    info = json.loads((root / "meta" / "info.json").read_text())
    assert info["fps"] == env_lib.CONTROL_HZ == 80 and info["total_episodes"] == 2
    # The wall time the dataset took is recorded with it.
    spent = demo_writer.demo_seconds(root)
    assert spent is not None and spent > 0 and demo_writer.demo_seconds(tmp_path / "elsewhere") is None
    # A rerun finds the dataset complete (and keeps its recorded time); other settings are refused.
    mtimes = {p: p.stat().st_mtime for p in staging.iterdir()}
    demos.generate(root, **kw)
    assert {p: p.stat().st_mtime for p in staging.iterdir()} == mtimes and demo_writer.demo_seconds(root) == spent
    with pytest.raises(ValueError, match="other settings"):
        demos.generate(root, **{**kw, "noise": 0.2})
    # The dataset holds its writer's settings: copied elsewhere without the staging folder, it still names
    # its tasks (what an adapted checkpoint's made.json tells its evaluations).
    assert demo_meta.read(root) == json.loads((staging / demo_writer.SETTINGS).read_text())
    moved = tmp_path / "moved" / "mw"
    shutil.copytree(root, moved)
    assert not demo_writer.staging_dir(moved).exists() and demo_meta.tasks(moved) == ["handle-press"]
