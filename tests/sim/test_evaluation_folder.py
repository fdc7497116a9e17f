"""What an evaluation folder binds and what it measures: the policy it holds (pinned by the identity the server
sends; another policy is refused), the tasks the policy names (an adapted checkpoint's, not its base's), a
first attempt that logged nothing binds nothing; no server is one clear error; videos play in real time and
are encoded without forking the process."""

from __future__ import annotations

import json
import os
import subprocess

import numpy as np
import pytest

from priorvla_jax.errors import UserError
from priorvla_jax.sim import episode_log, rollout
from priorvla_jax.sim import evaluate as ev

SIZE = 32


def ident(digest):
    return {"config_name": "priorvla_sim", "checkpoint": f"/ckpt/{digest}", "param_dtype": "float32",
            "num_steps": 10, "params_digest": digest}


def zeros14(i, request):
    return np.zeros((10, 14), np.float32)


def aloha(server, out_dir, **kw):
    base = dict(port=server.port, out_dir=str(out_dir), tasks=("transfer_cube",), modes=("easy",), seeds=(0,),
                execute_steps=5, max_steps=5, height=SIZE, width=SIZE, cameras=("cam_high",), connect_timeout=10.0)
    return ev.EvalConfig(**{**base, **kw})


def test_a_folder_refuses_another_policys_episodes(stub, tmp_path):
    first = stub(zeros14, metadata={"policy_id": ident("aaaa")})
    ev.evaluate(aloha(first, tmp_path), log=lambda _: None)
    assert json.loads((tmp_path / episode_log.SETTINGS_FILE).read_text())["policy"] == ident("aaaa")
    # A server of other weights (same config, other digest) may not add a seed to the folder...
    other = stub(zeros14, metadata={"policy_id": ident("bbbb")})
    with pytest.raises(UserError, match="holds episodes of priorvla_sim from /ckpt/aaaa .*digest aaaa.* asked now is "
                                        "priorvla_sim from /ckpt/bbbb .*digest bbbb"):
        ev.evaluate(aloha(other, tmp_path, seeds=(0, 1)), log=lambda _: None)
    assert other.requests == [] and len(episode_log.load_records(tmp_path)) == 1
    # ... nor may a server that does not say which policy it is (e.g. openpi's); the same policy may.
    anonymous = stub(zeros14)
    with pytest.raises(UserError, match="a policy that did not say which it is"):
        ev.evaluate(aloha(anonymous, tmp_path, seeds=(0, 1)), log=lambda _: None)
    same = stub(zeros14, metadata={"policy_id": ident("aaaa")})
    ev.evaluate(aloha(same, tmp_path, seeds=(0, 1)), log=lambda _: None)
    assert sorted(k[2] for k in episode_log.load_records(tmp_path)) == [0, 1]


def test_the_policys_tasks_are_evaluated_and_kept_on_resume(stub, tmp_path):
    """A server whose metadata names the tasks its policy was adapted to (made.json's evaluation.tasks) gets
    those tasks, not the base's 20; a rerun without --tasks runs the same tasks."""
    evaluation = {"benchmark": "metaworld", "execute_steps": 4, "max_steps": 4, "height": SIZE, "width": SIZE,
                  "cameras": ["corner"], "tasks": ["door-lock", "box-close"]}
    server = stub(lambda i, r: np.zeros((8, 4), np.float32), metadata={"evaluation": evaluation})
    config = ev.EvalConfig(port=server.port, out_dir=str(tmp_path), modes=("easy",), seeds=(10000,),
                           connect_timeout=10.0)
    results = ev.evaluate(config, log=lambda _: None)
    assert [e["task"] for e in results["episodes"]] == ["door-lock", "box-close"]
    from priorvla_jax.sim.metaworld import tasks

    assert {r["prompt"] for r in server.requests} == {tasks.prompt("door-lock"), tasks.prompt("box-close")}
    again = ev.evaluate(ev.EvalConfig(port=server.port, out_dir=str(tmp_path), modes=("easy",), seeds=(10000, 10001),
                                      connect_timeout=10.0), log=lambda _: None)
    assert sorted((e["task"], e["seed"]) for e in again["episodes"]) == sorted(
        (t, s) for t in ("door-lock", "box-close") for s in (10000, 10001))


def test_a_first_attempt_that_logged_nothing_binds_nothing(stub, tmp_path):
    """The server fails the first request: no episode is logged, so no settings are; a rerun with other
    settings then runs (the old client wrote settings.json first and refused it)."""
    failing = stub(lambda i, r: "the server broke")
    with pytest.raises(rollout.EvaluationError, match="the server broke"):
        ev.evaluate(aloha(failing, tmp_path), log=lambda _: None)
    assert not (tmp_path / episode_log.SETTINGS_FILE).exists()
    working = stub(zeros14)
    results = ev.evaluate(aloha(working, tmp_path, execute_steps=2), log=lambda _: None)
    assert results["settings"]["execute_steps"] == 2 and len(results["episodes"]) == 1


def test_no_server_is_one_clear_error(tmp_path):
    import socket

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    said = []
    config = ev.EvalConfig(benchmark="metaworld", port=port, out_dir=str(tmp_path), connect_timeout=0.5)
    with pytest.raises(UserError, match=f"no policy server at 127.0.0.1:{port} after 0 s") as err:
        ev.evaluate(config, log=said.append)
    assert isinstance(err.value, ConnectionError) and "\n" not in str(err.value)
    assert said == [f"connecting to the policy server at 127.0.0.1:{port} (waiting up to 0 s for it to start)"]


_FORKS = []
os.register_at_fork(before=lambda: _FORKS.append(1))  # counts the forks that run Python's at-fork hooks


@pytest.mark.parametrize("benchmark, fps", [("metaworld", 80), ("aloha", 50)])
def test_videos_play_at_the_benchmarks_control_rate_and_fork_nothing(tmp_path, benchmark, fps):
    """A benchmark's videos play in real time: its control rate, computed here from the simulator's own step
    (ALOHA: 20 ms; Meta-World: frame_skip x timestep). The encoder starts without a fork of this (JAX's
    multithreaded) process: no at-fork hook runs, where a preexec_fn (imageio's) runs them."""
    import imageio.v2 as imageio

    from priorvla_jax.sim import benchmarks, media

    env = benchmarks.get(benchmark).make_env(
        {"metaworld": "door-lock", "aloha": "transfer_cube"}[benchmark], "easy", "train",
        ("corner",) if benchmark == "metaworld" else ("cam_high",), 16, 16, 5, None)
    try:
        if benchmark == "metaworld":
            env.reset(0)
            sim = env._env  # the Meta-World env: its MuJoCo step times its frame skip
            step_s = sim.model.opt.timestep * sim.frame_skip
        else:
            step_s = 0.02  # gym-aloha's control period (50 Hz), its DT
    finally:
        env.close()
    assert benchmarks.get(benchmark).fps == pytest.approx(1 / step_s)
    frames = [np.full((15, 21, 3), 10 * i, np.uint8) for i in range(12)]  # odd sizes: the encoder pads
    before = len(_FORKS)
    media.write_video(tmp_path / "v.mp4", frames, benchmarks.get(benchmark).fps)
    assert len(_FORKS) == before, "writing a video forked the process with Python's at-fork hooks"
    with imageio.get_reader(tmp_path / "v.mp4") as reader:
        assert reader.get_meta_data()["fps"] == pytest.approx(fps)
        back = [f for f in reader]
    assert len(back) == 12 and back[0].shape == (16, 22, 3)
    assert abs(int(back[5][:15, :21].mean()) - 50) <= 3  # the pixels are the frame's (not rescaled)
    # The detector works: a Popen with a preexec_fn (what imageio's writer, and its reader above, do) runs them.
    before = len(_FORKS)
    subprocess.run(["true"], preexec_fn=lambda: None, check=True)
    assert len(_FORKS) == before + 1
