"""The training loop on tiny configs with non-degenerate parameters: what trains, the optimiser recipe,
overfitting, exact resume, checkpoints, non-finite stops, the dry run."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from priorvla_jax.models import param_labels, params_io, tree_paths
from priorvla_jax.tiny_checkpoint import nondegenerate
from priorvla_jax.training import checkpoints, sources, trainer
from priorvla_jax.training import config as config_lib
from priorvla_jax.training import optimizer as optimizer_lib
from priorvla_jax.training import state as state_lib


def tiny_config(tmp_path, name="priorvla_tiny", **overrides):
    cfg = config_lib.get_config(name)
    defaults = dict(exp_name="test", checkpoint_dir=str(tmp_path / "ckpt"), log_interval=1, save_interval=1000, num_train_steps=6)
    return dataclasses.replace(cfg, **{**defaults, **overrides})


@pytest.fixture(scope="module")
def tiny_params():
    cfg = config_lib.get_config("priorvla_tiny")
    model = cfg.build_model()
    return nondegenerate(jax.jit(model.init)(jax.random.key(0)), seed=1)


def source_for(cfg, **kw):
    return sources.SyntheticSource(cfg.base, cfg.loader.global_batch_size, seed=cfg.seed, num_examples=16, **kw)


def test_frozen_bit_identical_trainable_changed_and_resume_is_exact(tmp_path, tiny_params):
    """2k steps straight == k steps, stop, --resume k more: identical losses and parameters. The straight
    run also shows every frozen parameter bit-identical to its start and every trainable leaf changed."""
    straight_cfg = tiny_config(tmp_path, exp_name="straight", save_interval=3)
    straight = trainer.train(straight_cfg, source=source_for(straight_cfg), params=tiny_params, progress=False)

    trainable0, frozen0, groups = state_lib.split(straight_cfg.model, tiny_params)
    final = straight["state"]
    assert set(final.frozen) == set(frozen0) and frozen0
    for path, x in frozen0.items():
        assert final.frozen[path].dtype == jnp.bfloat16
        np.testing.assert_array_equal(np.asarray(final.frozen[path]), np.asarray(x), err_msg=path)
    changed_groups = {g: [] for g in set(groups.values())}
    for path, x in trainable0.items():
        assert final.trainable[path].dtype == jnp.float32
        changed_groups[groups[path]].append(bool(np.any(np.asarray(final.trainable[path]) != np.asarray(x))))
    assert set(changed_groups) == {"trainable", "scene_queries", "motor_queries", "action_queries"}
    for g, changed in changed_groups.items():
        assert all(changed), f"group {g}: {changed.count(False)} of {len(changed)} leaves unchanged"

    split_cfg = tiny_config(tmp_path, exp_name="split", save_interval=3)
    first = trainer.train(split_cfg, source=source_for(split_cfg), params=tiny_params, progress=False, stop_after=3)
    assert first["step"] == 3
    second = trainer.train(split_cfg, source=source_for(split_cfg), progress=False, resume=True)
    assert second["step"] == 6
    losses = lambda r: [(m["step"], m["loss"], m["grad_norm"]) for m in r["metrics"]]
    assert losses(first) + losses(second) == losses(straight)
    for part in ("trainable", "frozen", "ema"):
        a, b = getattr(straight["state"], part), getattr(second["state"], part)
        for path in a:
            np.testing.assert_array_equal(np.asarray(a[path]), np.asarray(b[path]), err_msg=f"{part} {path}")
    a_opt, b_opt = jax.tree.leaves(straight["state"].opt_state), jax.tree.leaves(second["state"].opt_state)
    for x, y in zip(a_opt, b_opt, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    # metrics.jsonl holds every logged step of both parts, in order.
    rows = [json.loads(line) for line in (second["exp_dir"] / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2, 3, 4, 5, 6]
    assert {"step", "loss", "grad_norm", "lr"} <= set(rows[0])


def test_checkpoint_layout_and_served_params_are_the_ema(tmp_path, tiny_params):
    cfg = tiny_config(tmp_path, num_train_steps=2, save_interval=2)
    result = trainer.train(cfg, source=source_for(cfg), params=tiny_params, progress=False)
    step_dir = result["exp_dir"] / "2"
    assert (step_dir / "params").is_dir() and (step_dir / "train_state").is_dir()
    model = cfg.build_model()
    served = tree_paths.flatten(params_io.restore_params(step_dir / "params", expected=model.param_shapes()))
    state = result["state"]
    for path, x in state.ema.items():
        np.testing.assert_array_equal(served[path], np.asarray(x), err_msg=path)
    assert any(np.any(np.asarray(state.ema[p]) != np.asarray(state.trainable[p])) for p in state.ema)
    # Reusing the experiment name needs --resume or --overwrite.
    with pytest.raises(trainer.ExperimentExistsError, match="--resume .* --overwrite"):
        trainer.train(cfg, source=source_for(cfg), params=tiny_params, progress=False)


def test_partial_save_never_looks_like_a_checkpoint(tmp_path, tiny_params, monkeypatch):
    cfg = tiny_config(tmp_path, num_train_steps=4, save_interval=2)
    calls = {"n": 0}
    real_save_params = params_io.save_params

    def crash_on_second_save(path, params):
        calls["n"] += 1
        real_save_params(path, params)
        if calls["n"] == 2:
            raise KeyboardInterrupt("killed mid-save")

    monkeypatch.setattr(params_io, "save_params", crash_on_second_save)
    with pytest.raises(KeyboardInterrupt):
        trainer.train(cfg, source=source_for(cfg), params=tiny_params, progress=False)
    exp_dir = checkpoints.experiment_dir(cfg.checkpoint_dir, cfg.name, cfg.exp_name)
    assert checkpoints.saved_steps(exp_dir) == [2]  # step 4's half-written save is not a checkpoint
    assert list(exp_dir.glob(".tmp-*"))
    monkeypatch.setattr(params_io, "save_params", real_save_params)
    resumed = trainer.train(cfg, source=source_for(cfg), progress=False, resume=True)
    assert resumed["step"] == 4 and not list(exp_dir.glob(".tmp-*"))
    assert checkpoints.saved_steps(exp_dir) == [4]


def test_keep_policy(tmp_path):
    exp = tmp_path / "exp"
    for s in (1000, 2000, 19000, 20000, 21000, 22000, 22500):
        (exp / str(s) / "train_state").mkdir(parents=True)
    deleted = checkpoints.apply_keep_policy(exp, keep_period=1000, keep_from=20000)
    assert deleted == [1000, 2000, 19000]
    assert checkpoints.saved_steps(exp) == [20000, 21000, 22000, 22500]


@pytest.mark.parametrize("pipelined", [True, False])
def test_non_finite_loss_stops_with_the_step_and_keeps_the_last_checkpoint(tmp_path, tiny_params, pipelined):
    """The pipelined loop reads the finite flag one step late; it still names step 3, and the save due at
    step 4 (after the bad step) is never written."""
    cfg = tiny_config(tmp_path, num_train_steps=6, save_interval=2, log_interval=100, pipelined_loop=pipelined)

    class PoisonedSource(sources.SyntheticSource):
        def batch_at(self, step):
            batch = super().batch_at(step)
            if step == 3:
                batch["actions"] = np.full_like(batch["actions"], np.nan)
            return batch

    with pytest.raises(trainer.NonFiniteError, match="at step 3"):
        trainer.train(cfg, source=PoisonedSource(cfg.base, 8, seed=0), params=tiny_params, progress=False)
    exp_dir = checkpoints.experiment_dir(cfg.checkpoint_dir, cfg.name, cfg.exp_name)
    assert checkpoints.saved_steps(exp_dir) == [2]
    restored = params_io.restore_params(exp_dir / "2" / "params")
    assert all(np.isfinite(np.asarray(x, np.float32)).all() for x in tree_paths.flatten(restored).values())


def test_learning_rate_multipliers_scale_the_update(tiny_params):
    """First update with a constant learning rate: each group's update = multiplier x the x1.0 rule."""
    cfg = config_lib.get_config("priorvla_tiny")
    trainable, _, groups = state_lib.split(cfg.model, tiny_params)
    grads = {p: jax.random.normal(jax.random.key(i), x.shape) for i, (p, x) in enumerate(sorted(trainable.items()))}
    multipliers = dict(cfg.optimizer.lr_multipliers)
    assert multipliers == {"scene_queries": 2.0, "motor_queries": 4.0, "action_queries": 4.0, "trainable": 1.0}
    tx = optimizer_lib.make_optimizer(cfg.optimizer, groups, learning_rate=1e-3)
    ref_cfg = dataclasses.replace(cfg.optimizer, lr_multipliers=tuple((g, 1.0) for g in multipliers))
    tx_ref = optimizer_lib.make_optimizer(ref_cfg, groups, learning_rate=1e-3)
    first_update = lambda t: jax.jit(lambda g, p: t.update(g, t.init(p), p)[0])(grads, trainable)
    updates, reference = first_update(tx), first_update(tx_ref)
    for path in trainable:
        want = multipliers[groups[path]] * np.asarray(reference[path])
        np.testing.assert_allclose(np.asarray(updates[path]), want, rtol=1e-6, atol=0, err_msg=path)
    assert any(np.any(np.asarray(reference[p])) for p in reference)


def test_schedule_starts_at_peak_over_warmup_plus_one():
    cfg = config_lib.OptimizerConfig(peak_lr=2.5e-5, decay_lr=2.5e-6, warmup_steps=1000, decay_steps=30000)
    s = optimizer_lib.lr_schedule(cfg)
    assert float(s(0)) == pytest.approx(2.5e-5 / 1001, rel=1e-6)
    assert float(s(1000)) == pytest.approx(2.5e-5, rel=1e-6)
    assert float(s(30000)) == pytest.approx(2.5e-6, rel=1e-5)
    mid = (1000 + 30000) / 2  # cosine half-way between peak and end
    assert float(s(mid)) == pytest.approx(2.5e-6 + (2.5e-5 - 2.5e-6) / 2, rel=1e-3)


def test_frozen_parameters_get_no_optimiser_state(tiny_params):
    cfg = config_lib.get_config("priorvla_tiny")
    state, _ = trainer.init_state(cfg, tiny_params)
    n_trainable = sum(x.size for x in state.trainable.values())
    n_opt = sum(x.size for x in jax.tree.leaves(state.opt_state))
    assert n_opt <= 2 * n_trainable + 16  # Adam's two moments over trainable leaves (+ counters), nothing else
    assert param_labels.trainable_count(cfg.model, tiny_params) == n_trainable


def test_tiny_model_overfits_one_fixed_batch(tmp_path, tiny_params):
    cfg = tiny_config(
        tmp_path,
        num_train_steps=300,
        ema_decay=None,
        loader=dataclasses.replace(config_lib.get_config("priorvla_tiny").loader, global_batch_size=4),
        optimizer=dataclasses.replace(
            config_lib.get_config("priorvla_tiny").optimizer, peak_lr=3e-3, decay_lr=1e-4, warmup_steps=0, decay_steps=300
        ),
    )
    src = sources.SyntheticSource(cfg.base, 4, seed=0, num_examples=4, fixed_batch=True, fixed_draws=True)
    result = trainer.train(cfg, source=src, params=tiny_params, progress=False)
    losses = [m["loss"] for m in result["metrics"]]
    assert losses[0] / losses[-1] >= 10, (losses[0], losses[-1])


def test_dry_run_full_size_priorvla(capsys):
    import train as train_entry

    train_entry.main(["train.py", "priorvla_robotwin_standard", "--dry-run"])
    out = capsys.readouterr().out
    # Exact: SigLIP 414,803,696 + AE 427,932,672 + its projections 2,165,792 + queries 98,304 (docs/architecture.md, "Parameters").
    assert "params trainable: 845000464" in out.splitlines()
    assert "params total: 3783630640" in out
    assert "scene_queries            scene_queries        2   float32" in out
    assert "vlm                      frozen               -  bfloat16" in out


def test_unknown_config_names_the_closest():
    import train as train_entry

    with pytest.raises(SystemExit, match="priorvla_tiny"):
        train_entry.main(["train.py", "priorvla_tinny", "--dry-run"])


def test_overrides_reach_the_config(capsys):
    import train as train_entry

    train_entry.main(["train.py", "priorvla_tiny", "--model.n-sq", "3", "--dry-run"])
    assert "scene_queries            scene_queries        2   float32              96" in capsys.readouterr().out


def test_run_flags_and_config_fields_are_one_cli(capsys):
    """train.py's own switches are flags of the same tyro CLI as the config's fields: before or after the
    config name, with their --no- forms, and listed with a help line in `train.py <config> --help`."""
    import train as train_entry

    options, config = train_entry._parse(["--dry-run", "priorvla_tiny", "--exp-name", "x", "--no-progress"])
    assert options.dry_run and not options.progress and config.exp_name == "x" and config.name == "priorvla_tiny"
    options, config = train_entry._parse(["priorvla_tiny", "--resume", "--no-resume", "--model.n-sq", "3"])
    assert not options.resume and config.model.n_sq == 3
    with pytest.raises(SystemExit) as info:
        train_entry.main(["train.py", "priorvla_tiny", "--help"])
    out = capsys.readouterr().out
    assert info.value.code == 0
    for flag in ("--resume", "--overwrite", "--dry-run", "--multihost", "--exp-name", "--model.n-sq"):
        assert flag in out, flag
    assert "continue from the latest checkpoint" in out and "the run's name under" in out


@pytest.fixture(scope="module")
def lerobot_config(tmp_path_factory, tiny_dataset):
    """priorvla_tiny on the tiny LeRobot dataset (libero layout) with its norm stats, two loader threads
    and augmentation: the real pipeline the pipelined loop prefetches from."""
    from priorvla_jax.data.compute_norm_stats import compute_norm_stats
    from priorvla_jax.data.lerobot_source import DatasetSpec

    base = config_lib.get_config("priorvla_tiny_libero")
    assets = tmp_path_factory.mktemp("assets")
    data = dataclasses.replace(base.data, dataset=DatasetSpec(root=str(tiny_dataset.root)), repack=tiny_dataset.repack,
                               assets_dir=str(assets))
    compute_norm_stats(data, progress=False)
    loader = dataclasses.replace(base.loader, num_workers=2, worker_type="thread", prefetch=3, augment=True)
    return dataclasses.replace(base, data=data, loader=loader)


def test_pipelined_loop_equals_the_synchronous_loop_bit_for_bit_across_a_resume(tmp_path, tiny_params, lerobot_config):
    """Prefetched batches on loader threads, lagged metric reads: the same losses and parameters as the
    synchronous loop, straight and when stopped after 2 steps and resumed."""
    kw = dict(checkpoint_dir=str(tmp_path / "ckpt"), log_interval=1, save_interval=2, num_train_steps=4)
    sync_cfg = dataclasses.replace(lerobot_config, exp_name="sync", pipelined_loop=False, **kw)
    pipe_cfg = dataclasses.replace(lerobot_config, exp_name="pipe", pipelined_loop=True, **kw)
    sync = trainer.train(sync_cfg, params=tiny_params, progress=False)
    first = trainer.train(pipe_cfg, params=tiny_params, progress=False, stop_after=2)
    assert first["step"] == 2
    resumed = trainer.train(pipe_cfg, params=tiny_params, progress=False, resume=True)
    assert resumed["step"] == 4
    losses = lambda r: [m["loss"] for m in r["metrics"]]  # noqa: E731
    assert losses(first) + losses(resumed) == losses(sync)
    assert len(set(losses(sync))) == 4  # the steps differ (not one batch repeated)
    for path, x in sync["state"].trainable.items():
        np.testing.assert_array_equal(np.asarray(resumed["state"].trainable[path]), np.asarray(x), err_msg=path)
