"""Where a run's first weights come from: the LoRA baseline on a plain pi0.5 base (openpi fills the missing
LoRA factors from a fresh init) and what its steps train; EMA off for LoRA (docs/architecture.md, "Parameters")."""

from __future__ import annotations

import dataclasses

import jax
import numpy as np
import pytest

from priorvla_jax.models import params_io, specs, tree_paths
from priorvla_jax.training import config as config_lib
from priorvla_jax.training import sources, trainer

LORA_STDDEV = 0.01  # openpi's LoRA init: A and B both N(0, 0.01^2)
PROJECTIONS = ("action_in_proj", "time_mlp_in", "time_mlp_out", "action_out_proj")


def _is_lora(path: str) -> bool:
    leaf = path.split("/")[-1]
    return leaf in ("lora_a", "lora_b") or leaf.endswith(("_lora_a", "_lora_b"))


def _lora_trains(path: str) -> bool:
    """The trainable sets (docs/architecture.md), written out independently of param_labels: LoRA factors, SigLIP, projections."""
    return _is_lora(path) or path.startswith("PaliGemma/img/") or path.split("/")[0] in PROJECTIONS


def test_every_lora_config_trains_without_ema():
    lora = [n for n in config_lib.names()
            if isinstance(config_lib.get_config(n).model, specs.Pi05FinetuneSpec)
            and config_lib.get_config(n).model.mode == "lora"]
    assert {"pi05_lora_sim", "pi05_lora_tiny", "pi05_lora_robotwin_standard"} <= set(lora)
    assert {n: config_lib.get_config(n).ema_decay for n in lora} == {n: None for n in lora}
    # ... and nothing else lost its EMA.
    assert config_lib.get_config("priorvla_sim").ema_decay == 0.99


def test_lora_starts_from_the_shipped_plain_base_and_trains_only_lora_siglip_projections(tmp_path):
    cfg = config_lib.get_config("pi05_lora_sim")
    base_dir = config_lib.get_config("priorvla_sim").weights.path
    base = tree_paths.flatten(params_io.restore_params(base_dir))
    assert not any(_is_lora(p) for p in base)  # a plain pi0.5 checkpoint

    model = cfg.build_model()
    start = tree_paths.flatten(trainer.initial_params(cfg, model))
    expected = tree_paths.flatten(model.param_shapes())
    assert set(start) == set(expected)
    lora_paths = sorted(p for p in start if _is_lora(p))
    assert set(start) - set(base) == set(lora_paths) and len(lora_paths) == 20  # 2 experts x (q, kv, attn_vec, gating, linear) x (a, b)
    for p in base:
        np.testing.assert_array_equal(np.asarray(start[p]), base[p], err_msg=p)
    for p in lora_paths:
        x = np.asarray(start[p], np.float64)
        assert x.shape == tuple(expected[p].shape), p
        # N(0, 0.01^2): mean within 5 standard errors, standard deviation within 10%.
        assert abs(x.mean()) < 5 * LORA_STDDEV / np.sqrt(x.size), (p, x.mean())
        assert abs(x.std() / LORA_STDDEV - 1) < 0.1, (p, x.std())
    firsts = [float(np.asarray(start[p]).reshape(-1)[0]) for p in lora_paths]
    assert len(set(firsts)) == len(firsts)  # an independent draw per leaf

    run_cfg = dataclasses.replace(
        cfg, exp_name="lora", checkpoint_dir=str(tmp_path / "ckpt"), num_train_steps=2, log_interval=1,
        save_interval=1000, loader=dataclasses.replace(cfg.loader, global_batch_size=2),
    )
    result = trainer.train(run_cfg, source=sources.SyntheticSource(cfg.base, 2, seed=0, num_examples=4), progress=False)
    state = result["state"]
    assert state.ema is None  # EMA off for LoRA
    trains = {p for p in start if _lora_trains(p)}
    assert set(state.trainable) == trains and set(state.frozen) == set(start) - trains
    unchanged = {p for p in trains if np.array_equal(np.asarray(state.trainable[p]), np.asarray(start[p], np.float32))}
    assert not unchanged, sorted(unchanged)[:5]
    # Frozen leaves are stored in bfloat16: the start rounded to it, bit for bit, after the steps.
    bf16 = jax.numpy.bfloat16
    for p, x in state.frozen.items():
        assert x.dtype == bf16, p
        np.testing.assert_array_equal(np.asarray(x), np.asarray(start[p]).astype(bf16), err_msg=p)


def test_a_partial_lora_checkpoint_is_a_mismatch(tmp_path):
    """Some LoRA factors stored but not all: neither a plain base nor a LoRA checkpoint."""
    cfg = config_lib.get_config("pi05_lora_tiny")
    model = cfg.build_model()
    params = tree_paths.flatten(jax.jit(model.init)(jax.random.key(0)))
    dropped = sorted(p for p in params if _is_lora(p))[0]
    params_io.save_params(tmp_path / "params", tree_paths.unflatten({p: np.asarray(x) for p, x in params.items() if p != dropped}))
    cfg = dataclasses.replace(cfg, weights=config_lib.WeightsConfig("openpi", str(tmp_path / "params")))
    with pytest.raises(params_io.ParamMismatchError, match=f"missing \\(1\\): {dropped}"):
        trainer.initial_params(cfg, model)


def test_shipped_paths_do_not_depend_on_the_working_directory(tmp_path, monkeypatch):
    """The project's own files (the shipped ALOHA base, its norm stats, the tiny tokenizer) are found from
    any directory; user paths (datasets, checkpoints, assets output) stay relative to the current one."""
    import pathlib

    repo = pathlib.Path(__file__).resolve().parents[2]
    monkeypatch.chdir(tmp_path)
    for name in ("pi05_lora_sim", "priorvla_sim"):
        cfg = config_lib.get_config(name)
        assert pathlib.Path(cfg.weights.path) == repo / "pretrained" / "pi05_sim_base" / "params"
        assert params_io.stored_shapes(cfg.weights.path)  # readable from here
        assert cfg.data.norm_stats_file() == repo / "pretrained" / "pi05_sim_base" / "assets" / "trossen" / "norm_stats.json"
        assert cfg.data.norm_stats_file().is_file()
        assert pathlib.Path(cfg.data.tokenizer_path).is_file()
        assert cfg.data.dataset.root == "data/aloha_sim_easy_adapt" and cfg.checkpoint_dir == "checkpoints"
    assert config_lib.get_config("pi05_sim_base").data.assets_dir == "assets/pi05_sim_base"  # an output
