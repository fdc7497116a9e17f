"""Scripted LIBERO demos: the dataset holds the expert's successful episode (from a fresh placement) frame for
frame in openpi's LIBERO layout, the project's LIBERO training config reads it (norm stats, a batch) and its
max_token_len holds every LIBERO prompt, a rerun resumes from the staging folder without simulating again,
the defaults are fresh placements and evaluation's images, and the benchmark states (evaluation's) are
refused unless asked for."""

from __future__ import annotations

import dataclasses
import json
import runpy

import numpy as np
import pytest

from priorvla_jax.errors import UserError
from priorvla_jax.sim import demo_writer
from priorvla_jax.sim.libero import demos, experts, suites
from priorvla_jax.sim.libero import env as env_lib

SUITE, TASK = "libero_object", 3  # "pick up the bbq sauce and place it in the basket" (~155 steps)
RES, SIZE = 32, 24  # render size, stored size (tiny: a camera costs ~55 ms a frame at any small size)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("libero_demos") / "ds"
    demos.generate(root, suite=SUITE, tasks=(TASK,), num_episodes=1, max_attempts=1, resolution=RES,
                   image_size=SIZE, antialias=False, repo_id="test/libero_demos")
    return root


def test_dataset_holds_the_staged_episode_in_openpis_layout(dataset):
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    staged = demo_writer.stage_path(demo_writer.staging_dir(dataset), demos.stage_name(SUITE, TASK), 0)
    with np.load(staged) as z:
        want = {k: z[k] for k in z.files}
    assert bool(want["success"]) and want["actions"].shape[1] == 7 and want["states"].shape[1] == 8
    ds = LeRobotDataset("test/libero_demos", root=dataset)
    assert len(ds) == len(want["states"]) > 50
    assert {"image", "wrist_image", "state", "actions"} <= set(ds.features)
    for t in (0, len(ds) // 2, len(ds) - 1):
        frame = ds[t]
        assert frame["task"] == "pick up the bbq sauce and place it in the basket"
        np.testing.assert_array_equal(frame["state"].numpy(), want["states"][t].astype(np.float32))
        np.testing.assert_array_equal(frame["actions"].numpy(), want["actions"][t])
        for key in demos.CAMERAS:
            image = np.round(frame[key].numpy() * 255).astype(np.uint8)  # LeRobot: float [3, H, W]
            np.testing.assert_array_equal(image, want[f"image_{key}"][t])
            assert image.shape == (3, SIZE, SIZE)  # the requests' size, not the render's
    # The actions close the gripper, lift and open it again over the basket (the expert's phases).
    gripper = want["actions"][:, 6]
    closed = np.flatnonzero(gripper > 0)
    assert gripper[0] < 0 and len(closed) > 10 and gripper[closed[-1] + 1:].max(initial=-1) < 0
    # From fresh placement 0, recorded as such.
    settings = json.loads((demo_writer.staging_dir(dataset) / demo_writer.SETTINGS).read_text())
    assert {k: settings[k] for k in ("init_states", "start_trial", "placement_seeds", "resolution", "image_size")} == {
        "init_states": "fresh", "start_trial": 0, "placement_seeds": env_lib.PLACEMENT_SEEDS, "resolution": RES,
        "image_size": SIZE}


def test_the_libero_training_config_reads_it(dataset, tmp_path):
    from priorvla_jax.data.compute_norm_stats import compute_stats
    from priorvla_jax.data.image_tools import resize_with_pad
    from priorvla_jax.data.loader import BatchBuilder
    from priorvla_jax.data.tokenizer import TINY_TOKENIZER_PATH
    from priorvla_jax.training.config import get_config

    config = get_config("priorvla_libero_object")
    # PaliGemma's tokenizer is not shipped (openpi's cache); the tiny one tokenises the same prompts.
    data = dataclasses.replace(config.data, dataset=dataclasses.replace(config.data.dataset, root=str(dataset)),
                               tokenizer_path=str(TINY_TOKENIZER_PATH))
    stats = compute_stats(data, progress=False)
    states = np.load(demo_writer.stage_path(demo_writer.staging_dir(dataset), demos.stage_name(SUITE, TASK), 0))["states"]
    np.testing.assert_allclose(stats["state"].mean, states.mean(0), rtol=1e-4, atol=1e-5)
    batch = BatchBuilder(data, stats).build([0, 7])
    assert batch["state"].shape[0] == 2 and batch["actions"].shape[:2] == (2, data.action_horizon)
    # image -> the base camera, wrist_image -> the left wrist (resized with padding to 224), no right wrist.
    with np.load(demo_writer.stage_path(demo_writer.staging_dir(dataset), demos.stage_name(SUITE, TASK), 0)) as z:
        for camera, key in (("base_0_rgb", "image"), ("left_wrist_0_rgb", "wrist_image")):
            want = resize_with_pad(z[f"image_{key}"][7].transpose(1, 2, 0), 224, 224)
            np.testing.assert_array_equal(batch["images"][camera][1], want, err_msg=camera)
    assert batch["image_masks"]["right_wrist_0_rgb"].tolist() == [False, False]
    assert batch["image_masks"]["base_0_rgb"].tolist() == [True, True]


def test_a_rerun_resumes_from_the_staging_folder(dataset, monkeypatch):
    import shutil

    def no_simulation(*a, **k):
        raise AssertionError("a staged episode was simulated again")

    monkeypatch.setattr(experts, "run_expert", no_simulation)
    kwargs = dict(suite=SUITE, tasks=(TASK,), num_episodes=1, max_attempts=1, resolution=RES, image_size=SIZE,
                  antialias=False, repo_id="test/libero_demos")
    demos.generate(dataset, **kwargs)  # complete: nothing to do
    shutil.rmtree(dataset)  # a run killed while writing: rewritten from the staged episode
    demos.generate(dataset, **kwargs)
    assert (dataset / "meta" / "info.json").is_file()
    for other in ({"resolution": 64}, {"image_size": 32}, {"start_trial": 1}):
        with pytest.raises(ValueError, match="other settings"):
            demos.generate(dataset, **{**kwargs, **other})


@pytest.fixture
def stub_sim(monkeypatch):
    """No simulator: the envs made (their configs) and the trials run are recorded; every episode fails."""
    made, tried = [], []

    class StubEnv:
        def __init__(self, config):
            made.append(config)
            self.config = config

        def close(self):
            pass

    def failing(env, trial):
        tried.append((env.config.task_id, trial))
        return experts.Episode(states=np.zeros((1, 8)), actions=np.zeros((1, 7), np.float32), success=False,
                               prompt="p", images={})

    monkeypatch.setattr(env_lib, "LiberoEnv", StubEnv)
    monkeypatch.setattr(experts, "run_expert", failing)
    return made, tried


def test_defaults_are_fresh_placements_at_evaluations_images(stub_sim, tmp_path):
    from priorvla_jax.sim.libero.evaluate import LiberoEvalConfig

    made, tried = stub_sim
    with pytest.raises(RuntimeError, match="no successful episode in fresh trials 0..3"):
        demos.generate(tmp_path / "ds", suite=SUITE, tasks=(TASK,), num_episodes=2)
    assert tried == [(TASK, 0), (TASK, 1), (TASK, 2), (TASK, 3)]  # 2 x num_episodes attempts
    evaluation = LiberoEvalConfig()
    (config,) = made
    assert config.init_states == "fresh"
    assert (config.resolution, config.image_size, config.antialias) == (
        evaluation.resolution, evaluation.image_size, evaluation.antialias) == (256, 224, True)


def test_benchmark_states_are_refused_unless_asked_for(stub_sim, tmp_path):
    made, tried = stub_sim
    root = tmp_path / "ds"
    with pytest.raises(UserError, match=r"--init-states benchmark: initial states 10..13 .*--allow-eval-states"):
        demos.generate(root, suite=SUITE, tasks=(TASK,), num_episodes=2, init_states="benchmark", start_trial=10)
    assert not made and not demo_writer.staging_dir(root).exists()  # refused before anything ran or was written
    with pytest.raises(UserError, match="--start-trial 50 leaves no benchmark initial state"):
        demos.generate(root, suite=SUITE, tasks=(TASK,), init_states="benchmark", start_trial=50,
                       allow_eval_states=True)
    with pytest.raises(RuntimeError, match="no successful episode in benchmark trials 48..49"):
        demos.generate(root, suite=SUITE, tasks=(TASK,), num_episodes=2, init_states="benchmark", start_trial=48,
                       allow_eval_states=True)
    assert tried == [(TASK, 48), (TASK, 49)] and made[0].init_states == "benchmark"  # capped at state 49
    settings = json.loads((demo_writer.staging_dir(root) / demo_writer.SETTINGS).read_text())
    assert (settings["init_states"], settings["start_trial"], settings["placement_seeds"]) == ("benchmark", 48, None)


def test_the_script_refuses_benchmark_states_in_one_line(stub_sim, tmp_path, monkeypatch, capsys):
    import pathlib
    import sys

    script = pathlib.Path(__file__).parents[3] / "scripts" / "libero" / "demos.py"
    monkeypatch.setattr(sys, "argv", [str(script), "--root", str(tmp_path / "ds"), "--init-states", "benchmark"])
    with pytest.raises(SystemExit) as exit_info:
        runpy.run_path(str(script), run_name="__main__")
    assert exit_info.value.code == 1
    err = capsys.readouterr().err
    assert err.startswith("libero/demos.py: error: --init-states benchmark: initial states 0..19 ")
    assert "pass --allow-eval-states" in err.splitlines()[0] and "Traceback" not in err


def test_a_staging_from_before_fresh_placements_is_refused(stub_sim, tmp_path):
    """A staging written before init_states was recorded holds benchmark-state episodes at their render size:
    today's defaults must not resume from it."""
    root = tmp_path / "ds"
    staging = demo_writer.staging_dir(root)
    staging.mkdir()
    old = {"benchmark": "libero", "suite": SUITE, "tasks": [TASK], "num_episodes": 1, "start_trial": 0,
           "resolution": RES, "antialias": False, "max_steps": 280}  # the old writer's keys
    (staging / demo_writer.SETTINGS).write_text(json.dumps(old))
    with pytest.raises(demo_writer.StagingSettingsError,
                       match=r"image_size: 32, init_states: 'benchmark'.*asked for image_size: 24, init_states: 'fresh'"):
        demos.generate(root, suite=SUITE, tasks=(TASK,), num_episodes=1, resolution=RES, image_size=SIZE,
                       antialias=False)
    assert not stub_sim[0]


def test_every_libero_prompt_fits_the_libero_configs_max_token_len():
    """The real PaliGemma tokenizer is not available offline, so its token counts are bounded: a SentencePiece
    model with byte fallback segments text into pieces that each cover at least one character, or one byte
    of a character it lacks, so a text has at most as many pieces as UTF-8 bytes, plus one for the "dummy
    prefix" piece it may put in front (the space meta-symbol, itself a piece). pi0.5's prompt without state
    (what the LIBERO configs use, openpi's LIBERO recipe) is BOS + encode(cleaned task) + encode("\n"); with
    discrete state it would be BOS + encode("Task: <task>, State: <8 bins>;\nAction: "), each bin at most
    3 digits. Every prompt of the suites the configs train on and of their LIBERO-PRO variants (evaluated
    with the same models: `_lan` paraphrases, `_task` new instructions; suites.task_prompt), from the
    installed package, fits with room; the bound holds on the project's own byte-fallback SentencePiece
    model."""
    from priorvla_jax.data.tokenizer import TINY_TOKENIZER_PATH, PromptTokenizer
    from priorvla_jax.training.config import get_config
    from priorvla_jax.training.configs.libero import LIBERO_SUITES

    def languages(suite):
        bench = suites.benchmark(suite)
        return [bench.get_task(i).language for i in range(bench.n_tasks)]

    bases = {key: f"libero_{key}" for key in LIBERO_SUITES}
    for key, suite in bases.items():  # the configs' task filters are the package's languages
        assert LIBERO_SUITES[key] == tuple(languages(suite)), suite
    prompts = {suites.task_prompt(s, i) for s in suites.SUITES if suites.base_suite(s) in bases.values()
               for i in range(suites.num_tasks(s))}
    assert len(prompts) > 100  # 40 base tasks, 40 paraphrases, ~40 new tasks

    def bound(prompt: str, discrete_state: bool) -> int:
        cleaned = prompt.strip().replace("_", " ").replace("\n", " ")
        if discrete_state:
            text = f"Task: {cleaned}, State: {' '.join(['255'] * env_lib.STATE_DIM)};\nAction: "
            return 1 + len(text.encode()) + 1
        return 1 + (len(cleaned.encode()) + 1) + (len(b"\n") + 1)

    for key in LIBERO_SUITES:
        for variant in ("priorvla", "pi05_full"):
            config = get_config(f"{variant}_libero_{key}")
            data = config.data
            assert data.discrete_state_input is False  # openpi's pi0.5 LIBERO recipe: no state in the prompt
            limit = min(data.max_token_len, config.base.max_token_len)
            worst = max(prompts, key=lambda p: bound(p, data.discrete_state_input))
            assert bound(worst, data.discrete_state_input) <= limit, (config.name, worst, limit)
    # 89 bytes: libero_spatial_task's "pick the akita black bowl not between the plate and the ramekin ...".
    assert max(bound(p, False) for p in prompts) == 93 and limit == 200
    assert max(bound(p, True) for p in prompts) <= 200  # with the state in the prompt too
    tiny = {d: PromptTokenizer(str(TINY_TOKENIZER_PATH), 10_000, discrete_state_input=d) for d in (False, True)}
    state = np.full(env_lib.STATE_DIM, 0.999)  # bin 255 everywhere
    for p in prompts:
        for d, tok in tiny.items():
            assert len(tok.token_ids(p, state)) <= bound(p, d), p
