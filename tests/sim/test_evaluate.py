"""The closed-loop evaluation client against a stub policy server speaking openpi's websocket protocol."""

from __future__ import annotations

import json
import math
import pathlib

import numpy as np
from PIL import Image
import pytest

from priorvla_jax.sim import episode_log, rollout, stats
from priorvla_jax.sim import evaluate as ev
from priorvla_jax.sim.aloha import experts, scenes

H = 10  # chunk length the stub returns
SIZE = 64


def zeros(i, request):
    return np.zeros((H, 14), np.float32)


def config_for(server, out_dir, **kw):
    base = dict(host="127.0.0.1", port=server.port, out_dir=str(out_dir), height=SIZE, width=SIZE,
                connect_timeout=10.0)
    return ev.EvalConfig(**{**base, **kw}).resolved()


# --- Wilson interval ---
def wilson_by_quadratic(k, n, z):
    """Independent route: the interval's ends are the roots p of (p - k/n)^2 = z^2 p (1 - p) / n."""
    ph = k / n
    a, b, c = 1 + z * z / n, -(2 * ph + z * z / n), ph * ph
    disc = math.sqrt(b * b - 4 * a * c)
    return (-b - disc) / (2 * a), (-b + disc) / (2 * a)


@pytest.mark.parametrize("k,n", [(0, 10), (10, 10), (3, 10), (1, 1), (0, 1), (17, 50), (49, 50)])
def test_wilson_matches_quadratic_roots(k, n):
    from scipy.stats import norm

    z = norm.ppf(0.975)
    low, high = stats.wilson_interval(k, n)
    ref_low, ref_high = wilson_by_quadratic(k, n, z)
    assert low == pytest.approx(max(0.0, ref_low), abs=1e-12)
    assert high == pytest.approx(min(1.0, ref_high), abs=1e-12)
    assert 0 <= low <= k / n <= high <= 1
    if k == 0:
        assert low == 0.0 and high > 0
    if k == n:
        assert high == 1.0 and low < 1


def test_wilson_rejects_empty():
    with pytest.raises(ValueError, match="n >= 1"):
        stats.wilson_interval(0, 0)


# --- the client against the stub ---
def test_zero_policy_runs_resumes_and_reports(stub, tmp_path):
    server = stub(zeros)
    k, max_steps, seeds = 3, 10, (0, 1)
    config = config_for(server, tmp_path, tasks=("transfer_cube",), modes=("easy", "hard"), seeds=seeds,
                        execute_steps=k, max_steps=max_steps, cameras=("cam_high",))
    results = ev.evaluate(config, log=lambda _: None)

    # k actions per query: every episode runs to the cap and asks ceil(steps / k) times.
    per_episode = math.ceil(max_steps / k)
    assert len(server.requests) == 4 * per_episode and server.connections == 1
    req = server.requests[0]
    assert req["state"].shape == (14,) and req["state"].dtype == np.float32
    assert set(req["images"]) == {"cam_high"} and req["images"]["cam_high"].shape == (3, SIZE, SIZE)
    assert req["prompt"] == "Transfer the cube."

    on_disk = json.loads((tmp_path / ev.RESULTS_FILE).read_text())
    assert on_disk["summary"] == results["summary"]
    assert [(e["mode"], e["seed"]) for e in on_disk["episodes"]] == [("easy", 0), ("easy", 1), ("hard", 0), ("hard", 1)]
    for e in on_disk["episodes"]:
        assert {"task", "mode", "seed", "success", "steps", "max_reward"} <= set(e)
        assert e["task"] == "transfer_cube" and e["steps"] == max_steps and e["success"] is False
        assert e["queries"] == per_episode and 0 <= e["max_reward"] <= 4
    assert [(r["task"], r["mode"]) for r in on_disk["summary"]] == [("transfer_cube", "easy"), ("transfer_cube", "hard")]
    for row in on_disk["summary"]:
        assert row["n"] == 2 and row["successes"] == 0 and row["rate"] == 0.0
        assert (row["wilson_low"], row["wilson_high"]) == pytest.approx(stats.wilson_interval(0, 2))
        group = [e for e in on_disk["episodes"] if e["mode"] == row["mode"]]
        assert row["reached"] == {str(r): sum(e["max_reward"] >= r for e in group) for r in (1, 2, 3, 4)}
    with Image.open(tmp_path / ev.PLOT_FILE) as img:
        img.verify()
    assert len((tmp_path / episode_log.EPISODES_FILE).read_text().splitlines()) == 4

    # Rerun: nothing new is simulated or requested (not even a connection); the report is identical, the
    # server's metadata (the provenance) included, though this run never saw the server.
    assert on_disk["server_metadata"] == {"stub": True, "action_horizon": H}
    again = ev.evaluate(config, log=lambda _: None)
    assert len(server.requests) == 4 * per_episode and server.connections == 1
    assert json.loads((tmp_path / ev.RESULTS_FILE).read_text()) == on_disk
    assert json.loads(json.dumps(again)) == on_disk

    # Extend the seed list: only the new seed runs (per mode).
    more = dataclasses_replace(config, seeds=(0, 1, 2))
    ev.evaluate(more, log=lambda _: None)
    assert len(server.requests) == 6 * per_episode and server.connections == 2
    assert len((tmp_path / episode_log.EPISODES_FILE).read_text().splitlines()) == 6

    # Other settings in the same folder are refused.
    with pytest.raises(ValueError, match="other settings"):
        ev.evaluate(dataclasses_replace(config, execute_steps=5), log=lambda _: None)


def dataclasses_replace(config, **kw):
    import dataclasses

    return dataclasses.replace(config, **kw)


def direct_replay(make_env, actions):
    """States before every step and the first success step of `actions` run open-loop in the env."""
    env = make_env(cameras=())
    states = [env.reset(0)["state"]]
    for t, a in enumerate(actions):
        result = env.step(a)
        states.append(result.observation["state"])
        if result.success:
            return np.stack(states), t + 1
    raise AssertionError("the scripted plan does not succeed open-loop")


def test_scripted_replay_executes_k_of_each_chunk(stub, tmp_path, make_env):
    """The stub replays the scripted expert's joint trajectory, chunk i = plan[i*k : i*k + H]. The client must
    execute exactly the first k actions of each chunk, in order: then the state in request i is the open-loop
    state after i*k plan steps (MuJoCo is deterministic), and the episode stops at the plan's first success."""
    k = 4
    plan = experts.plan("transfer_cube", 0, scenes.sample_scene(scenes.SceneConfig(), 0, np.zeros((1, 2))))
    pad = np.concatenate([plan, np.repeat(plan[-1:], H, 0)]).astype(np.float32)
    states, first_success = direct_replay(make_env, pad.astype(np.float64))
    server = stub(lambda i, request: pad[i * k: i * k + H])
    config = config_for(server, tmp_path, tasks=("transfer_cube",), modes=("easy",), seeds=(0,), execute_steps=k,
                        cameras=("cam_high",), save_videos=True)
    results = ev.evaluate(config, log=lambda _: None)
    (episode,) = results["episodes"]
    assert episode["success"] is True and episode["max_reward"] == 4
    assert episode["steps"] == first_success < config.max_steps  # stopped at the first success
    assert len(server.requests) == math.ceil(episode["steps"] / k) == episode["queries"]
    for i, request in enumerate(server.requests):
        np.testing.assert_array_equal(request["state"], states[i * k], err_msg=f"request {i}")
    assert results["summary"] == [{"task": "transfer_cube", "mode": "easy", "n": 1, "successes": 1, "rate": 1.0,
                                   "wilson_low": pytest.approx(stats.wilson_interval(1, 1)[0]), "wilson_high": 1.0,
                                   "reached": {"1": 1, "2": 1, "3": 1, "4": 1}}]
    import imageio.v2 as imageio

    video = tmp_path / "videos" / "transfer_cube_easy_seed0.mp4"
    with imageio.get_reader(video) as reader:
        shapes = [frame.shape for frame in reader]
    assert len(shapes) == episode["steps"] + 1  # the reset frame and one per step
    assert set(shapes) == {(*config.video_size, 3)} != {(config.height, config.width, 3)}  # rendered apart


def test_text_frame_names_the_episode(stub, tmp_path):
    server = stub(lambda i, request: "Traceback: boom" if i == 2 else zeros(i, request))
    config = config_for(server, tmp_path, tasks=("insertion",), modes=("easy",), seeds=(7,), execute_steps=2,
                        max_steps=20, cameras=("cam_high",))
    with pytest.raises(rollout.EvaluationError, match=r"(?s)insertion/easy/seed 7: query 3 failed.*Traceback: boom"):
        ev.evaluate(config, log=lambda _: None)
    assert not (tmp_path / episode_log.EPISODES_FILE).exists()  # the failed episode is not recorded as finished


def test_short_chunk_is_an_error(stub, tmp_path):
    server = stub(lambda i, request: np.zeros((2, 14), np.float32))
    config = config_for(server, tmp_path, tasks=("transfer_cube",), modes=("easy",), seeds=(0,), execute_steps=5,
                        max_steps=10, cameras=("cam_high",))
    with pytest.raises(rollout.EvaluationError, match=r"transfer_cube/easy/seed 0: .*2 actions per chunk.*execute_steps=5"):
        ev.evaluate(config, log=lambda _: None)


def test_videos_without_ffmpeg_write_nothing(stub, tmp_path, monkeypatch):
    monkeypatch.setattr(ev, "video_support", lambda: "rollout videos need `imageio-ffmpeg`")
    server = stub(zeros)
    messages = []
    config = config_for(server, tmp_path, tasks=("transfer_cube",), modes=("easy",), seeds=(0,), execute_steps=5,
                        max_steps=5, cameras=("cam_high",), save_videos=True)
    ev.evaluate(config, log=messages.append)
    assert any("imageio-ffmpeg" in m and "no videos" in m for m in messages)
    assert not (tmp_path / "videos").exists()


def test_truncated_log_line_is_rerun(tmp_path):
    (tmp_path / episode_log.EPISODES_FILE).write_text(
        json.dumps({"task": "insertion", "mode": "hard", "seed": 3, "success": True, "steps": 5, "max_reward": 4})
        + "\n" + '{"task": "insertion", "mode": "ha')
    assert list(episode_log.load_records(tmp_path)) == [("insertion", "hard", 3)]
    episode_log.append_record(tmp_path, {"task": "insertion", "mode": "hard", "seed": 4, "success": False, "steps": 5,
                                "max_reward": 0})
    assert list(episode_log.load_records(tmp_path)) == [("insertion", "hard", 3), ("insertion", "hard", 4)]


def test_config_errors():
    # Unset settings resolve to the policy's, then to the benchmark's (the shipped ALOHA models' 112 px, k = 25).
    config = ev.EvalConfig().resolved()
    assert (config.benchmark, config.execute_steps, config.height, config.host) == ("aloha", 25, 112, "127.0.0.1")
    assert ev.EvalConfig().resolved({"execute_steps": 10, "height": 64}).execute_steps == 10
    assert ev.EvalConfig(execute_steps=3).resolved({"execute_steps": 10}).execute_steps == 3
    env = config.env("insertion", "hard")
    assert env.config.scene == scenes.SceneConfig(mode="hard", pool="eval")
    env.close()
    with pytest.raises(ValueError, match="tasks"):
        ev.EvalConfig(benchmark="aloha", tasks=("stack",))
    with pytest.raises(ValueError, match="tasks must be distinct metaworld tasks"):  # checked once it is known
        ev.EvalConfig(tasks=("transfer_cube",)).resolved({"benchmark": "metaworld"})
    with pytest.raises(ValueError, match="benchmark"):
        ev.EvalConfig(benchmark="robosuite")
    with pytest.raises(ValueError, match="modes"):
        ev.EvalConfig(modes=("medium",))
    with pytest.raises(ValueError, match="execute_steps"):
        ev.EvalConfig(execute_steps=0)
    with pytest.raises(ValueError, match="temporal_ensemble"):
        ev.EvalConfig(temporal_ensemble=-0.1)
    # Settings written before temporal ensembling existed still resume: the key appears only when it is set.
    assert "temporal_ensemble" not in ev.EvalConfig().resolved().settings()
    assert ev.EvalConfig(temporal_ensemble=0.01).resolved().settings()["temporal_ensemble"] == 0.01
    with pytest.raises(ValueError, match="seeds"):
        ev.EvalConfig(seeds=(1, 1))


class _RecordingEnv:
    """Stands in for AlohaSimEnv in run_episode: records the executed actions, never succeeds."""

    def __init__(self, max_steps):
        self.max_steps, self.t, self.max_reward, self.executed = max_steps, 0, 0, []

    def reset(self, seed):
        self.t, self.executed = 0, []
        return {"t": 0}

    def step(self, action, observe=True):
        self.executed.append(np.asarray(action))
        self.t += 1
        from priorvla_jax.sim.episode import StepResult

        return StepResult({"t": self.t}, 0, False, self.t >= self.max_steps)


@pytest.mark.parametrize("k,m", [(1, 0.0), (2, 0.5), (3, 0.01)])
def test_temporal_ensemble_averages_the_chunks_covering_each_step(k, m):
    """Chunk q (queried at step q k) predicts 100 q + j for its j-th step. Executed at step s: the mean over
    the queries q with 0 <= s - q k < H, oldest first weighted exp(-m i), of 100 q + (s - q k)."""
    horizon, steps = 6, 20
    env = _RecordingEnv(steps)
    queries = []

    def infer(obs):
        q = len(queries)
        queries.append(obs["t"])
        return {"actions": np.repeat((100.0 * q + np.arange(horizon))[:, None], 14, 1)}

    record, _ = rollout.run_episode(env, infer, "transfer_cube", "easy", 0, k, temporal_ensemble=m)
    assert queries == list(range(0, steps, k)) and record["queries"] == len(queries)
    for s, action in enumerate(env.executed):
        covering = [q for q in range(len(queries)) if 0 <= s - q * k < horizon]
        weights = [math.exp(-m * i) for i in range(len(covering))]
        want = sum(w * (100 * q + s - q * k) for w, q in zip(weights, covering)) / sum(weights)
        np.testing.assert_allclose(action, want, rtol=1e-12, err_msg=f"step {s}")
    # Without it, each chunk's own first k actions run.
    queries.clear()
    rollout.run_episode(env, infer, "transfer_cube", "easy", 0, k)
    want = [100 * q + j for q in range(len(queries)) for j in range(k)][:steps]
    np.testing.assert_array_equal([a[0] for a in env.executed], want)


def test_checkpoint_is_evaluated_in_process_and_pinned(tmp_path):
    """`checkpoint` runs the policy in this process (no server at host:port): the episodes run, results name
    the checkpoint, and the same folder refuses another checkpoint's episodes."""
    import shutil

    from priorvla_jax.training import config as config_lib

    base = pathlib.Path(__file__).parents[2] / config_lib.SIM_BASE_DIR
    config = ev.EvalConfig(port=1, out_dir=str(tmp_path / "out"), tasks=("transfer_cube",), modes=("hard",),
                           hard_pool="train", seeds=(5000,), execute_steps=10, max_steps=20, height=112,
                           width=112, checkpoint=str(base))
    results = ev.evaluate(config, log=lambda _: None)
    (episode,) = results["episodes"]
    assert episode["steps"] == 20 and episode["queries"] == 2 and episode["seed"] == 5000
    assert results["server_metadata"]["checkpoint"] == str(base.resolve())
    assert results["settings"]["checkpoint"] == str(base.resolve())
    # A rerun has nothing to run and loads no policy, yet keeps the whole results.json, provenance included.
    before = json.loads((tmp_path / "out" / ev.RESULTS_FILE).read_text())
    ev.evaluate(config, log=lambda _: None)
    assert json.loads((tmp_path / "out" / ev.RESULTS_FILE).read_text()) == before

    other = tmp_path / "copy"
    shutil.copytree(base, other)
    with pytest.raises(ValueError, match="other settings"):
        ev.evaluate(dataclasses_replace(config, checkpoint=str(other)), log=lambda _: None)
    with pytest.raises(FileNotFoundError, match="no params/ in"):
        dataclasses_replace(config, checkpoint=str(tmp_path))


# --- several episodes at once ---
def test_episodes_at_once_are_the_episodes_one_at_a_time():
    """Five Meta-World episodes (two tasks, Easy and Hard) against a policy whose chunk depends on the request's
    state, image pixels and noise_seed: three at once (each env in a worker process, slots handed on, an env
    remade when the task changes, nothing rendered between queries) give the records and every query's
    request of one at a time in this process with an env that renders every step."""
    import functools

    config = ev.EvalConfig(benchmark="metaworld", tasks=("reach", "drawer-open"), cameras=("corner",), height=48,
                           width=48, max_steps=30, execute_steps=4).resolved()

    def policy(seen):
        def infer(r):
            assert r["noise_seed"] not in seen, "a noise seed was drawn twice"
            seen[r["noise_seed"]] = (r["state"].tobytes(), r["images"]["corner"].tobytes(), r["prompt"])
            rng = np.random.default_rng(r["noise_seed"])
            pixels = r["images"]["corner"].mean() / 255.0
            return {"actions": np.tanh(rng.normal(size=(6, 4)) + pixels - r["state"][None, :]).astype(np.float32)}
        return infer

    specs = [rollout.EpisodeSpec(key=(t, m, s), env_key=(t, m), task=t, mode=m, seed=s)
             for t, m, s in [("reach", "easy", 3), ("reach", "easy", 4), ("reach", "hard", 3),
                             ("drawer-open", "easy", 3), ("drawer-open", "hard", 5)]]
    runs = {}
    for n in (1, 3):  # one at a time rendering every step's request; three at once rendering what is sent
        seen, records = {}, {}
        rollout.run_episodes(specs, functools.partial(ev.env_for, config), policy(seen), n,
                             lambda spec, record, frames, out=records: out.__setitem__(spec.key, record),
                             k=4, action_dim=4, noise_seeds=True, observe_every_step=n == 1)
        runs[n] = (seen, {key: {f: v for f, v in r.items() if f != "wall_s"} for key, r in records.items()})
    (seen1, records1), (seen3, records3) = runs[1], runs[3]
    assert records3 == records1 and len(records1) == len(specs)
    assert seen3 == seen1 and len(seen1) == sum(r["queries"] for r in records1.values())
    assert all(r["steps"] == 30 or r["success"] for r in records1.values())


def test_an_env_worker_that_fails_is_one_clear_error():
    """A reply the episode cannot use, in a worker process: the run stops with the episode's own message."""
    import functools

    config = ev.EvalConfig(benchmark="metaworld", tasks=("reach",), cameras=("corner",), height=48, width=48,
                           max_steps=30, execute_steps=4).resolved()
    specs = [rollout.EpisodeSpec(key=("reach", "easy", s), env_key=("reach", "easy"), task="reach", mode="easy",
                                 seed=s) for s in (1, 2)]
    with pytest.raises(rollout.EvaluationError, match=r"episode reach/easy/seed [12]: expected actions \[H, 4\]"):
        rollout.run_episodes(specs, functools.partial(ev.env_for, config),
                             lambda r: {"actions": np.zeros((6, 14), np.float32)}, 2, lambda *a: None, k=4,
                             action_dim=4)
