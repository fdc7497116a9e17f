"""The LIBERO evaluation client against an in-process stub server that replays the scripted expert's actions
chunk by chunk: LIBERO's success on a LIBERO-Object and a LIBERO-Spatial episode, openpi's request and
replanning protocol, results with Wilson intervals, a plot and videos; a rerun resumes without a server."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from priorvla_jax.sim.libero import env as env_lib
from priorvla_jax.sim.libero import evaluate as ev
from priorvla_jax.sim.libero import experts
from priorvla_jax.sim.stats import wilson_interval

RES = 64  # cameras' render size (the requests are still 224 x 224)
H = 8  # the stub's chunk length


def expert_plan(suite: str, task_id: int, trial: int) -> np.ndarray:
    """The expert's actions [T, 7] in one episode, on a blind env (same physics, no cameras)."""
    env = env_lib.LiberoEnv(env_lib.LiberoConfig(suite=suite, task_id=task_id, cameras=False))
    try:
        ep = experts.run_expert(env, trial)
    finally:
        env.close()
    assert ep.success, (suite, task_id, trial)
    return ep.actions


def replaying_stub(stub, plan: np.ndarray, replan: int):
    """A server answering query q with the plan's actions [q * replan, q * replan + H), zero-padded."""

    def reply(q, request):
        chunk = plan[q * replan: q * replan + H]
        return np.concatenate([chunk, np.zeros((H - len(chunk), 7), np.float32)]).astype(np.float32)

    return stub(reply, horizon=H, metadata={"policy": "libero"})


# The tasks' language as openpi's LIBERO client sends it (task.language of LIBERO's benchmark), written out.
LANGUAGE = {("libero_object", 3): "pick up the bbq sauce and place it in the basket",
            ("libero_spatial", 2): "pick up the black bowl from table center and place it on the plate"}


@pytest.mark.parametrize("suite, task_id, trial", [("libero_object", 3, 1), ("libero_spatial", 2, 0)])
def test_expert_replay_through_the_client_succeeds_and_resumes(stub, tmp_path, suite, task_id, trial):
    plan = expert_plan(suite, task_id, trial)
    server = replaying_stub(stub, plan, replan=5)
    config = ev.LiberoEvalConfig(suite=suite, tasks=(task_id,), num_trials=trial + 1, port=server.port,
                                 out_dir=str(tmp_path), resolution=RES, antialias=False, save_videos=True,
                                 video_size=(64, 64), connect_timeout=10.0)
    # A folder that already holds the earlier trials (failed) resumes: only the missing trial runs, so the
    # stub's replies belong to one episode, and the summary pools both.
    name = ev.task_names(suite)[task_id]
    with open(tmp_path / "episodes.jsonl", "a") as f:
        for earlier in range(trial):
            f.write(json.dumps({"task": name, "mode": suite, "seed": earlier, "success": False, "steps": 1,
                                "max_reward": 0, "queries": 1, "wall_s": 0.0, "task_id": task_id}) + "\n")
    results = ev.evaluate(config, log=lambda _: None)

    ep = results["episodes"][-1]
    assert (ep["task"], ep["seed"], ep["success"]) == (name, trial, True), ep
    assert ep["steps"] == len(plan) and ep["queries"] == -(-len(plan) // 5) == len(server.requests)
    # The requests are openpi's LIBERO client's.
    for req in server.requests:
        assert set(req) == {"observation/image", "observation/wrist_image", "observation/state", "prompt"}
        assert req["observation/image"].shape == req["observation/wrist_image"].shape == (224, 224, 3)
        assert req["observation/image"].dtype == np.uint8 and req["observation/state"].dtype == np.float64
        assert req["prompt"] == LANGUAGE[(suite, task_id)]
    assert req["observation/state"].shape == (8,)
    # Per task and for the suite: n, successes and the Wilson interval of the log's episodes.
    k, n = 1, trial + 1  # the replayed episode succeeded, the earlier ones failed
    low, high = wilson_interval(k, n)
    row = results["summary"][0]
    assert (row["task_id"], row["n"], row["successes"], row["wilson_low"], row["wilson_high"]) == (task_id, n, k, low,
                                                                                                    high)
    assert results["suite"]["n"] == n and results["suite"]["successes"] == k
    assert results["settings"]["max_steps"] == {"libero_object": 280, "libero_spatial": 220}[suite]
    assert (tmp_path / ev.PLOT_FILE).stat().st_size > 0
    assert [p.name for p in (tmp_path / "videos").iterdir()] == [f"task{task_id:02d}_trial{trial:02d}.mp4"]

    # A rerun has nothing to run: no server is asked (port 1), the results are the same.
    before = json.loads((tmp_path / ev.RESULTS_FILE).read_text())
    again = ev.evaluate(dataclasses.replace(config, port=1), log=lambda _: None)
    assert again == before
    # Other settings in the same folder are refused.
    with pytest.raises(ValueError, match="other settings"):
        ev.evaluate(dataclasses.replace(config, replan_steps=4), log=lambda _: None)


def test_short_chunks_are_an_error_naming_the_episode(stub, tmp_path):
    server = stub(lambda q, r: np.zeros((3, 7), np.float32), horizon=3)
    config = ev.LiberoEvalConfig(suite="libero_object", tasks=(0,), num_trials=1, port=server.port,
                                 out_dir=str(tmp_path), resolution=32, antialias=False, num_steps_wait=0,
                                 connect_timeout=10.0)
    with pytest.raises(ev.rollout.EvaluationError, match="seed 0.*fewer than execute_steps=5"):
        ev.evaluate(config, log=lambda _: None)


def test_config_errors():
    with pytest.raises(ValueError, match="num_trials"):
        ev.LiberoEvalConfig(num_trials=51)
    with pytest.raises(ValueError, match="0..9 of libero_goal"):
        ev.LiberoEvalConfig(suite="libero_goal", tasks=(10,))
    with pytest.raises(ValueError, match="unknown LIBERO suite"):
        ev.LiberoEvalConfig(suite="libero_object_env")


def test_a_folder_refuses_another_policys_episodes(stub, tmp_path):
    """The folder's episodes were run by policy A (settings.json pins its identity); a server of policy B may
    not add trials: refused before any env is made or request sent, naming both."""
    from priorvla_jax.errors import UserError

    config = ev.LiberoEvalConfig(suite="libero_object", tasks=(0,), num_trials=2, port=None, out_dir=str(tmp_path),
                                 resolution=RES, antialias=False, connect_timeout=10.0)
    pinned = {"config_name": "priorvla_libero_object", "checkpoint": "/a", "param_dtype": "bfloat16",
              "num_steps": 10, "params_digest": "aaaa"}
    (tmp_path / "settings.json").write_text(json.dumps({**config.settings(), "policy": pinned}))
    (tmp_path / "episodes.jsonl").write_text(json.dumps(
        {"task": ev.task_names("libero_object")[0], "mode": "libero_object", "seed": 0, "success": True,
         "steps": 1, "max_reward": 1, "queries": 1, "wall_s": 0.0, "task_id": 0}) + "\n")
    server = stub(lambda q, r: np.zeros((H, 7), np.float32), horizon=H,
                  metadata={"policy_id": {**pinned, "checkpoint": "/b", "params_digest": "bbbb"}})
    config = dataclasses.replace(config, port=server.port)
    with pytest.raises(UserError, match="holds episodes of priorvla_libero_object from /a .*asked now is "
                                        "priorvla_libero_object from /b"):
        ev.evaluate(config, log=lambda _: None)
    assert server.requests == []


def test_a_lan_folder_evaluated_with_the_base_tasks_prompts_is_not_resumed(tmp_path):
    """Before _lan / _task variants sent their BDDL's instruction they sent the base task's: a folder made
    then (its settings without "prompts") is refused, so no folder mixes the two prompts."""
    from priorvla_jax.errors import UserError

    config = ev.LiberoEvalConfig(suite="libero_object_lan", tasks=(0,), num_trials=2, out_dir=str(tmp_path),
                                 resolution=RES, antialias=False, connect_timeout=1.0)
    old = {k: v for k, v in config.settings().items() if k != "prompts"}
    (tmp_path / "settings.json").write_text(json.dumps(old))
    (tmp_path / "episodes.jsonl").write_text(json.dumps(
        {"task": ev.task_names("libero_object_lan")[0], "mode": "libero_object_lan", "seed": 0, "success": False,
         "steps": 1, "max_reward": 0, "queries": 1, "wall_s": 0.0, "task_id": 0}) + "\n")
    with pytest.raises(UserError, match="other settings .prompts: None; asked for prompts: 'bddl'"):
        ev.evaluate(config, log=lambda _: None)
