"""The evaluation client on Meta-World: the expert's actions replayed chunk by chunk by a stub server reach
Meta-World's success; the settings come from the server's metadata; results carry per-group rows."""

from __future__ import annotations

import hashlib
import json
import math

import numpy as np
import pytest

from priorvla_jax.sim import evaluate as ev
from priorvla_jax.sim import rollout
from priorvla_jax.sim.metaworld import env as env_lib
from priorvla_jax.sim.metaworld import experts, scenes, tasks

SIZE = 48
H = 8


def wilson_95(k: int, n: int) -> tuple[float, float]:
    """The Wilson score 95% interval, written out here (not sim/stats.py's): with p = k / n and z the standard
    normal's 0.975 quantile, (p + z^2/2n -+ z sqrt(p(1-p)/n + z^2/4n^2)) / (1 + z^2/n)."""
    z = 1.959963984540054
    p = k / n
    center, half = p + z**2 / (2 * n), z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2))
    return (center - half) / (1 + z**2 / n), (center + half) / (1 + z**2 / n)


def expert_actions(task: str, seed: int, mode: str) -> np.ndarray:
    """The expert's actions [T, 4] in episode (task, mode, seed), up to its first success."""
    env = env_lib.MetaWorldEnv(env_lib.MetaWorldConfig(task=task, cameras=(), scene=scenes.SceneConfig(mode=mode, pool="eval")))
    try:
        ep = experts.run_expert(env, seed, extra_steps=0)
    finally:
        env.close()
    assert ep.success
    return ep.actions


def test_expert_replay_succeeds_through_the_client(stub, tmp_path):
    """Open-loop replay of the expert's actions (the env is deterministic given the seed): success exactly
    where the expert succeeded, in Easy and in Hard (eval pool), k actions executed per query."""
    task, seeds, k = "button-press-topdown", (10_000, 10_001), 5
    plans = {(m, s): expert_actions(task, s, m) for m in ("easy", "hard") for s in seeds}
    order = [(m, s) for m in ("easy", "hard") for s in seeds]  # evaluation order: task, mode, seed
    counts = {key: 0 for key in order}
    state = {"episode": 0}

    def reply(i, request):
        # Episodes run in order and each ends at its success, after ceil(len(plan) / k) queries.
        key = order[state["episode"]]
        q = counts[key]
        if q * k >= len(plans[key]):  # the previous episode is over: move to the next one
            state["episode"] += 1
            key = order[state["episode"]]
            q = counts[key]
        counts[key] += 1
        plan = plans[key]
        chunk = plan[q * k: q * k + H]
        return np.concatenate([chunk, np.zeros((H - len(chunk), 4), np.float32)]).astype(np.float32)

    settings = {"benchmark": "metaworld", "execute_steps": k, "max_steps": 150, "height": SIZE, "width": SIZE,
                "cameras": ["corner"]}
    server = stub(reply, horizon=H, metadata={"evaluation": settings})
    config = ev.EvalConfig(port=server.port, out_dir=str(tmp_path), tasks=(task,), seeds=seeds, connect_timeout=10.0,
                           save_videos=True, video_size=(64, 80))
    results = ev.evaluate(config, log=lambda _: None)
    assert results["settings"] == {**settings, "noise": "episode", "hard_pool": "eval", "prompt": None}
    req = server.requests[0]
    assert set(req) == {"state", "images", "prompt", "noise_seed"} and req["state"].shape == (4,)
    # The noise of every query is its episode's and index's (an independent blake2b of the same text).
    first = hashlib.blake2b(f"{task}/easy/seed {seeds[0]}/query 0".encode(), digest_size=8).digest()
    assert req["noise_seed"] == int.from_bytes(first, "little") >> 1
    assert {c: v.shape for c, v in req["images"].items()} == {"corner": (3, SIZE, SIZE)}
    assert req["prompt"] == tasks.prompt(task)
    for e in results["episodes"]:
        assert e["success"] and e["steps"] == len(plans[(e["mode"], e["seed"])]), e
        assert e["queries"] == -(-e["steps"] // k)
    assert [(r["mode"], r["successes"], r["n"]) for r in results["summary"]] == [("easy", 2, 2), ("hard", 2, 2)]
    assert results["summary"][0]["reached"] == {"1": 2}
    low, high = wilson_95(2, 2)
    assert low == pytest.approx(0.3423802275066531, abs=1e-12)  # 2 / (2 + z^2), by hand
    for r in results["summary"]:
        assert (r["rate"], r["wilson_low"], r["wilson_high"]) == pytest.approx((1.0, low, high), abs=1e-9), r
    groups = [{key: value for key, value in g.items() if not key.startswith("wilson_")} for g in results["groups"]]
    assert groups == [{"group": "easy", "mode": m, "tasks": [task], "n": 2, "successes": 2, "rate": 1.0}
                      for m in ("easy", "hard")]
    for g in results["groups"]:
        assert (g["wilson_low"], g["wilson_high"]) == pytest.approx((low, high), abs=1e-9), g
    assert sorted(p.name for p in (tmp_path / "videos").iterdir()) == [
        f"{task}_{m}_seed{s}.mp4" for m in ("easy", "hard") for s in seeds]
    # A rerun resumes from the folder's own settings without any server.
    before = json.loads((tmp_path / ev.RESULTS_FILE).read_text())
    ev.evaluate(ev.EvalConfig(port=1, out_dir=str(tmp_path), tasks=(task,), seeds=seeds), log=lambda _: None)
    assert json.loads((tmp_path / ev.RESULTS_FILE).read_text()) == before


def test_wrong_action_size_is_an_error_naming_the_episode(stub, tmp_path):
    server = stub(lambda i, r: np.zeros((H, 14), np.float32), horizon=H)
    config = ev.EvalConfig(benchmark="metaworld", port=server.port, out_dir=str(tmp_path), tasks=("drawer-open",),
                           modes=("easy",), seeds=(1,), height=SIZE, width=SIZE, connect_timeout=10.0)
    try:
        ev.evaluate(config, log=lambda _: None)
    except rollout.EvaluationError as err:
        assert "drawer-open/easy/seed 1" in str(err) and "[H, 4]" in str(err)
    else:
        raise AssertionError("a 14-D reply on Meta-World must fail")
