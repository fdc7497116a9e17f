"""The README main job (scripts/quickstart.py) and the base's pretraining script, run end to end at a few
steps: demos are generated when missing, training starts from the right weights, and the outputs are what
serve_policy.py and the evaluation client read."""

import json
import pathlib

import ml_dtypes
import numpy as np
import pytest


def test_pretrain_script_exports_a_servable_base_that_priorvla_loads(tmp_path):
    from priorvla_jax.models import params_io, tree_paths
    from priorvla_jax.serving.policy import Policy
    from priorvla_jax.training import config as config_lib
    from priorvla_jax.training.vision_stage import VisionStageConfig
    from scripts.aloha import pretrain_base as pretrain_sim_base

    vision = VisionStageConfig(scenes_per_task=2, views_per_scene=2, steps=2, batch_size=4)
    with pytest.raises(ValueError, match="warm-up .500 steps. must end before the cosine"):
        pretrain_sim_base.main(steps=2, dataset_root=str(tmp_path / "demos"), checkpoint_dir=str(tmp_path / "ckpt"))
    out = pretrain_sim_base.main(
        episodes_per_task=1, steps=2, warmup_steps=1, dataset_root=str(tmp_path / "demos"), out=str(tmp_path / "base"),
        checkpoint_dir=str(tmp_path / "ckpt"), assets_dir=str(tmp_path / "assets"), demo_workers=1,
        vision=vision, vision_workers=1)
    made = json.loads((out / "made.json").read_text())
    # The vision stage ran on its own scenes (never a demo, validation or evaluation seed) and is recorded.
    stage = made["vision_stage"]
    # 2 tasks x 2 scenes x 2 views, each seen by the 3 cameras.
    assert stage["renders"] == 2 * 2 * 2 * 3 and stage["scene_seeds"][0] >= 200_000 and stage["config"]["steps"] == 2
    assert len(stage["val_rmse_m"]) == 6 and set(stage["val_rmse_m_by"]) == set(vision.cameras)
    assert made["steps"] == 2 and made["data"]["episodes"] == 2 and made["data"]["mode"] == "hard"
    assert made["num_train_steps"] == 2 and made["optimizer"]["decay_steps"] == 2  # --steps: the cosine ends there
    assert made["data"]["seeds_tried"] == {"transfer_cube": [0, 0], "insertion": [0, 0]}
    assert made["data"]["episode_steps"] == 400 and made["data"]["noise"] == config_lib.SIM_DEMO_NOISE
    assert made["data"]["image_size"] == list(config_lib.SIM_DEMO_SIZE) and made["discrete_state_input"] is True
    assert "cpu" in made["hardware"].lower()
    assert (out / "assets" / "trossen" / "norm_stats.json").is_file()
    # The export is the last checkpoint's served weights, as the trainer saved them.
    exported = tree_paths.flatten(params_io.restore_params(out / "params"))
    saved = tree_paths.flatten(params_io.restore_params(tmp_path / "ckpt" / "pi05_sim_base" / "pretrain" / "2" / "params"))
    assert exported.keys() == saved.keys() and all(np.array_equal(exported[k], saved[k]) for k in saved)
    # The base holds the stage's SigLIP, frozen, so exactly its weights at the frozen storage dtype (bf16).
    stage_img = tree_paths.flatten(params_io.restore_params(tmp_path / "ckpt" / "pi05_sim_base" / "pretrain.vision_stage" / "siglip"))
    kernel = "PaliGemma/img/head/kernel"
    as_frozen = np.asarray(stage_img["head/kernel"]).astype(ml_dtypes.bfloat16).astype(np.float32)
    np.testing.assert_array_equal(np.asarray(exported[kernel], np.float32), as_frozen)
    assert np.abs(stage_img["head/kernel"]).max() > 1e-2  # not openpi's zero-initialised head
    assert made["sampling"] == {"early_frames": 60, "early_frame_repeat": 4} and made["params"].startswith("EMA")
    # --weights live exports the optimiser's weights of the same step: the frozen SigLIP as in the EMA export,
    # the trained weights a warm-up step or two away from their EMA.
    live_out = pretrain_sim_base.main(
        export_only=True, weights="live", dataset_root=str(tmp_path / "demos"), out=str(tmp_path / "live"),
        checkpoint_dir=str(tmp_path / "ckpt"), assets_dir=str(tmp_path / "assets"))
    live = tree_paths.flatten(params_io.restore_params(live_out / "params"))
    assert json.loads((live_out / "made.json").read_text())["params"].startswith("live")
    assert live.keys() == exported.keys()
    for k in (k for k in live if k.startswith("PaliGemma/img/")):
        np.testing.assert_array_equal(live[k], exported[k])
    moved = [k for k in live if not k.startswith("PaliGemma/img/") and not np.array_equal(live[k], exported[k])]
    assert len(moved) > 10 and max(np.abs(live[k] - exported[k]).max() for k in moved) < 1e-3
    # It serves as is, and PriorVLA's weight loader takes it (PE = its action expert).
    policy = Policy.from_checkpoint("pi05_sim_base", out, param_dtype="float32", warmup=False)
    obs = {"state": np.zeros(14, np.float32), "images": {c: np.zeros((3, 56, 56), np.uint8) for c in
           ("cam_high", "cam_left_wrist", "cam_right_wrist")}, "prompt": "Transfer the cube."}
    assert np.isfinite(policy.infer(obs)["actions"]).all()
    import dataclasses

    from priorvla_jax.models import priorvla
    from priorvla_jax.training import trainer

    cfg = config_lib.get_config("priorvla_sim")
    cfg = dataclasses.replace(cfg, weights=dataclasses.replace(cfg.weights, path=str(out / "params")))
    params = tree_paths.flatten(trainer.initial_params(cfg, cfg.build_model()))
    pe = [k for k in exported if priorvla.is_prior_expert_path(k)]
    assert len(pe) > 10
    for k in pe:  # PE = the base's action expert and projections; AE starts as a copy
        np.testing.assert_array_equal(params[k], exported[k])
        np.testing.assert_array_equal(params[priorvla._as_adaptation_path(k)], exported[k])
    assert params["PaliGemma/llm/embedder/input_embedding"].shape == exported["PaliGemma/llm/embedder/input_embedding"].shape
    # --init-from: a new run from the export's weights on an existing dataset, with the export's norm stats;
    # the frozen SigLIP is the export's exactly (a random init would not be), the trained weights two steps away.
    with pytest.raises(FileNotFoundError, match="no params/ there"):
        pretrain_sim_base.main(init_from=str(tmp_path / "nowhere"), dataset_root=str(tmp_path / "demos"))
    with pytest.raises(FileNotFoundError, match="existing dataset"):
        pretrain_sim_base.main(init_from=str(out), dataset_root=str(tmp_path / "no_data"))
    cont = pretrain_sim_base.main(
        init_from=str(out), steps=2, peak_lr=1e-4, warmup_steps=1, exp_name="phase2", dataset_root=str(tmp_path / "demos"),
        out=str(tmp_path / "phase2"), checkpoint_dir=str(tmp_path / "ckpt"), assets_dir=str(tmp_path / "assets2"))
    assert (tmp_path / "assets2" / "trossen" / "norm_stats.json").read_bytes() == \
        (out / "assets" / "trossen" / "norm_stats.json").read_bytes()
    made2 = json.loads((cont / "made.json").read_text())
    assert made2["continued_from"]["init_from"] == str(out.resolve()) and made2["continued_from"]["made"]["steps"] == 2
    assert made2["recipe"].startswith("pi0.5 continued") and made2["steps"] == 2
    assert made2["optimizer"]["peak_lr"] == 1e-4 and made2["optimizer"]["decay_steps"] == 2
    second = tree_paths.flatten(params_io.restore_params(cont / "params"))
    for k in (k for k in second if k.startswith("PaliGemma/img/")):
        np.testing.assert_array_equal(second[k], exported[k])
    moved = [k for k in second if not k.startswith("PaliGemma/img/") and not np.array_equal(second[k], exported[k])]
    assert moved and max(np.abs(second[k] - exported[k]).max() for k in moved) < 1e-2


def test_main_job_adapts_the_shipped_base_to_the_heldout_tasks_and_prints_its_success_table(tmp_path, capsys):
    """The README's main job on a tiny budget: 1 demo of each held-out task simulated, PriorVLA from the shipped
    Meta-World base for 2 steps, 1 episode per task and mode evaluated with videos, the table printed from the
    episode log; a rerun does nothing and prints the same table."""
    from priorvla_jax.sim.metaworld import tasks
    from scripts import quickstart

    kw = dict(demos_per_task=1, steps=2, episodes=1, out_dir=str(tmp_path / "runs"),
              dataset_root=str(tmp_path / "easy"), max_steps=12)
    record = quickstart.main(**kw)
    captured = capsys.readouterr()
    out = captured.out
    # The evaluation shows its progress, as training does: episodes done and successes so far.
    assert "metaworld episodes" in captured.err and "successes=" in captured.err
    heldout = tasks.ml45_split()["test"]
    info = json.loads((tmp_path / "easy" / "meta" / "info.json").read_text())
    assert info["total_episodes"] == len(heldout) == 5
    staged = sorted(p.name.split("_seed")[0].removesuffix("_easy") for p in (tmp_path / "easy.staging").rglob("*.npz"))
    assert sorted(set(staged)) == sorted(heldout)  # (a failed seed stays staged beside the kept one)
    cell = tmp_path / "runs" / "priorvla_mw" / "cells" / "priorvla" / "fewshot1"
    rows = [json.loads(line) for line in (cell / "heldout" / "episodes.jsonl").read_text().splitlines()]
    assert sorted((r["task"], r["mode"]) for r in rows) == sorted((t, m) for t in heldout for m in ("easy", "hard"))
    for mode in ("easy", "hard"):
        k = sum(bool(r["success"]) for r in rows if r["mode"] == mode)
        line = next(x for x in out.splitlines() if x.startswith("| priorvla | fewshot1 |"))
        assert f"({k}/5)" in line.split("|")[4 if mode == "easy" else 5], line
    assert len(list((cell / "heldout" / "videos").glob("*.mp4"))) == 10
    assert f"videos: {cell / 'heldout' / 'videos'}/" in out
    ckpt = tmp_path / "runs" / "priorvla_mw" / record["checkpoint"]
    assert ckpt.name == "2" and (ckpt / "params").is_dir() and (ckpt / "assets" / "metaworld" / "norm_stats.json").is_file()
    assert f"python serve_policy.py --config priorvla_mw --checkpoint {ckpt}" in out
    again = quickstart.main(**kw)
    out2 = capsys.readouterr().out
    assert again == record and not [x for x in out2.splitlines() if x.startswith(("training ", "evaluating "))]
    table = [x for x in out.splitlines() if x.startswith("| priorvla |")]
    assert table and table == [x for x in out2.splitlines() if x.startswith("| priorvla |")]
    # The checkpoint says what it is for (made.json): the held-out tasks, the base's evaluation settings.
    made = json.loads((ckpt / "made.json").read_text())
    base_eval = json.loads((pathlib.Path(__file__).parents[1] / "pretrained" / "pi05_mw_base" / "made.json")
                           .read_text())["evaluation"]
    assert made["evaluation"] == {**base_eval, "tasks": list(heldout), "policy_config": "priorvla_mw"}
    assert made["config"] == "priorvla_mw" and made["model"]["dtype"] == "float32"
    _readme_serve_then_evaluate(ckpt, heldout, tmp_path)


def _readme_command(prefix: str) -> list[str]:
    """The flags of README.md's documented command that starts with `prefix`."""
    import shlex

    readme = (pathlib.Path(__file__).parents[1] / "README.md").read_text().splitlines()
    (line,) = [x for x in readme if x.startswith(prefix)]
    return shlex.split(line.split("#")[0])[len(shlex.split(prefix)):]


def _readme_serve_then_evaluate(ckpt, heldout, tmp_path):
    """README's serve command (the main job's checkpoint, no dtype flag) then its evaluation command, as
    written but for the port, folder and a short budget: the episodes are the held-out tasks the checkpoint
    was adapted to, not the base's 20, and the policy is served in float32 (its own dtype)."""
    import threading

    from priorvla_jax.serving import cli
    from priorvla_jax.serving.policy import Policy
    from priorvla_jax.serving.server import PolicyServer
    from priorvla_jax.sim import evaluate as ev

    serve = _readme_command("python serve_policy.py")
    assert "--param-dtype" not in serve
    serve[serve.index("--checkpoint") + 1] = str(ckpt)
    args = cli.parse_args(serve)
    dtype = args.param_dtype or cli.served_dtype(args.config, args.checkpoint)
    policy = Policy.from_checkpoint(args.config, args.checkpoint, param_dtype=dtype, num_steps=args.num_steps)
    assert policy.metadata["evaluation"]["tasks"] == list(heldout) and policy.param_dtype == "float32"
    server, ready = PolicyServer(policy, port=0), threading.Event()
    thread = threading.Thread(target=lambda: __import__("asyncio").run(server.serve(ready)), daemon=True)
    thread.start()
    try:
        assert ready.wait(60)
        flags = _readme_command("python scripts/evaluate.py --benchmark metaworld --port 8000")
        import tyro

        config = tyro.cli(ev.EvalConfig, args=["--benchmark", "metaworld", "--port", "8000", *flags,
                                               "--port", str(server.bound_port), "--out-dir", str(tmp_path / "eval"),
                                               "--seeds", "10000", "--max-steps", "8"])
        results = ev.evaluate(config, log=lambda _: None)
    finally:
        server.stop()
        thread.join(30)
    assert sorted({e["task"] for e in results["episodes"]}) == sorted(heldout)
    assert len(results["episodes"]) == 2 * len(heldout)  # Easy and Hard, one seed
    assert results["settings"]["execute_steps"] == made_k(ckpt)
    assert json.loads((tmp_path / "eval" / "settings.json").read_text())["policy"]["params_digest"] == \
        policy.params_digest


def made_k(ckpt) -> int:
    return json.loads((ckpt / "made.json").read_text())["evaluation"]["execute_steps"]
