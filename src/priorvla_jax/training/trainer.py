"""The training loop: `python train.py <config>` (see train.py) ends up in `train(config)`.

Only trainable parameters are differentiated and optimised; frozen ones are a separate, bfloat16 input of
the step. Per-step randomness is `fold_in(key(seed), step)`; batches are a pure function of (seed, step);
so a resumed run reproduces the uninterrupted one exactly.
"""

from __future__ import annotations

import dataclasses
import json
import math
import pathlib
import shutil
import time
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import optax

from priorvla_jax.errors import UserError
from priorvla_jax.models import model as model_lib
from priorvla_jax.models import param_labels, params_io, pi05, tree_paths
from priorvla_jax.models.observation import Observation
from priorvla_jax.models.priorvla import PriorVLA
from priorvla_jax.training import checkpoints, sharding
from priorvla_jax.training import made as made_lib
from priorvla_jax.training import state as state_lib
from priorvla_jax.training.config import TrainConfig
from priorvla_jax.training.optimizer import lr_schedule, make_optimizer


class NonFiniteError(UserError, FloatingPointError):
    """A non-finite loss or gradient norm; training stops and the last good checkpoint stays as it was."""


class ExperimentExistsError(UserError, FileExistsError):
    """The experiment directory holds a run; --resume or --overwrite says what to do with it."""


class UsageError(UserError, ValueError):
    """Options that do not go together (or a required one missing)."""


# --- weights ------------------------------------------------------------------------------------------------


def initial_params(config: TrainConfig, model) -> dict:
    """Random init, an openpi pi0.5 checkpoint (PriorVLA: PE = it, AE = a copy, fresh queries) or ours."""
    w = config.weights
    rng = jax.random.key(config.seed)
    if w.source == "none":
        return jax.jit(model.init)(rng)
    if w.path is None:
        raise ValueError(f"weights.source={w.source!r} needs weights.path (an Orbax params/ directory)")
    if w.source == "openpi":
        base = model.pi05 if isinstance(model, PriorVLA) else model
        pi05_params = restore_pi05(w.path, base, rng)
        return model.init_from_pi05(pi05_params, rng) if isinstance(model, PriorVLA) else pi05_params
    if w.source == "checkpoint":
        return params_io.restore_params(w.path, expected=model.param_shapes())
    raise ValueError(f"unknown weights.source {w.source!r}; expected none, openpi or checkpoint")


def restore_pi05(path, model: pi05.Pi05, rng) -> dict:
    """A pi0.5 checkpoint for `model`. Under a LoRA model, a plain checkpoint (no LoRA factor at all, e.g.
    openpi's pi05_base or our shipped bases) gets its LoRA factors from a fresh init, as openpi does;
    a checkpoint with some but not all of them is a mismatch."""
    expected = tree_paths.flatten(model.param_shapes())
    lora = {p: tuple(x.shape) for p, x in expected.items() if pi05.is_lora_path(p)}
    if not lora or set(lora) & set(params_io.stored_shapes(path)):
        return params_io.restore_params(path, expected=model.param_shapes())
    plain = tree_paths.unflatten({p: x for p, x in expected.items() if p not in lora})
    params = tree_paths.flatten(params_io.restore_params(path, expected=plain))
    params.update(pi05.init_lora_leaves(model.config, lora, rng))
    return tree_paths.unflatten(params)


# --- the step -----------------------------------------------------------------------------------------------


def make_train_step(config: TrainConfig, model, tx: optax.GradientTransformation):
    """(state, batch) -> (state, metrics). The batch is the loader's dict; noise and time are drawn for the
    whole global batch from fold_in(seed, step) (or taken from the batch's optional "noise" and "time"),
    then split into micro-batches; each adds its loss sum over the global count of (valid) steps, so
    accumulation equals one big batch, the masked mean included."""
    schedule = lr_schedule(config.optimizer)
    accum = config.grad_accum_steps
    base_key = jax.random.key(config.seed)

    def loss_fn(trainable, frozen, batch, noise, time, count):
        """This (micro-)batch's share of the global mean: its loss sum over the global count, so that the
        shares (and their gradients) of the micro-batches add up to the global masked mean exactly."""
        params = state_lib.merge(trainable, frozen)
        per_step = model.compute_loss(
            params, None, Observation.from_batch(batch, config.base.camera_keys), batch["actions"], noise=noise, time=time
        )
        total, _ = model_lib.masked_loss_sum(per_step, batch["action_is_pad"] if config.mask_padded_actions else None)
        return total / count

    def train_step(state: state_lib.TrainState, batch):
        rng = jax.random.fold_in(base_key, state.step)
        if "noise" in batch:  # a batch may carry its own flow-matching draws (a fully fixed batch)
            noise, time = batch["noise"], batch["time"]
        else:
            noise, time = model_lib.flow_matching_draws(rng, batch["actions"])
        grad_fn = jax.value_and_grad(loss_fn)
        # The count of the global batch (all steps, or the valid ones): every micro-batch divides by it.
        pad = batch["action_is_pad"] if config.mask_padded_actions else None
        count = jnp.maximum(model_lib.masked_loss_sum(jnp.zeros(batch["action_is_pad"].shape), pad)[1], 1.0)
        if accum == 1:
            loss, grads = grad_fn(state.trainable, state.frozen, batch, noise, time, count)
        else:
            micro = jax.tree.map(lambda x: x.reshape(accum, x.shape[0] // accum, *x.shape[1:]), (batch, noise, time))

            def body(carry, mb):
                loss_sum, grad_sum = carry
                b, n, t = mb
                loss, grads = grad_fn(state.trainable, state.frozen, b, n, t, count)
                return (loss_sum + loss, jax.tree.map(jnp.add, grad_sum, grads)), None

            zeros = jax.tree.map(jnp.zeros_like, state.trainable)
            (loss, grads), _ = jax.lax.scan(body, (jnp.zeros((), jnp.float32), zeros), micro)
        updates, opt_state = tx.update(grads, state.opt_state, state.trainable)
        trainable = optax.apply_updates(state.trainable, updates)
        ema = state.ema
        if ema is not None:
            d = config.ema_decay
            ema = jax.tree.map(lambda old, new: d * old + (1 - d) * new, ema, trainable)
        new_state = dataclasses.replace(state, step=state.step + 1, trainable=trainable, opt_state=opt_state, ema=ema)
        metrics = {"loss": loss, "grad_norm": optax.tree.norm(grads), "lr": schedule(state.step)}
        return new_state, metrics

    return train_step


def init_state(config: TrainConfig, params) -> tuple[state_lib.TrainState, optax.GradientTransformation]:
    trainable, frozen, groups = state_lib.split(config.model, params)
    if not trainable:
        raise ValueError(f"config {config.name!r} has no trainable parameters")
    tx = make_optimizer(config.optimizer, groups)
    opt_state = (jax.eval_shape if _abstract(trainable) else lambda f, x: f(x))(tx.init, trainable)
    # The EMA starts as a copy (its own buffers: the step donates the state).
    ema = None if config.ema_decay is None else (dict(trainable) if _abstract(trainable) else jax.tree.map(jnp.copy, trainable))
    step = jax.ShapeDtypeStruct((), jnp.int32) if _abstract(trainable) else jnp.zeros((), jnp.int32)
    return state_lib.TrainState(step=step, trainable=trainable, frozen=frozen, opt_state=opt_state, ema=ema), tx


def _abstract(tree) -> bool:
    return any(isinstance(x, jax.ShapeDtypeStruct) for x in jax.tree.leaves(tree))


# --- checkpoint helpers -------------------------------------------------------------------------------------


def served_params(state: state_lib.TrainState) -> dict:
    """What `params/` holds: the EMA weights when EMA is on, merged with the frozen ones."""
    return state_lib.merge(state.ema if state.ema is not None else state.trainable, state.frozen)


def live_params(state: state_lib.TrainState) -> dict:
    """The optimiser's current weights merged with the frozen ones (the EMA lags them early in a run)."""
    return state_lib.merge(state.trainable, state.frozen)


def restore_state(config: TrainConfig, step_dir: pathlib.Path) -> state_lib.TrainState:
    """The whole training state saved at `step_dir` (host arrays; no mesh, no data)."""
    model = config.build_model()
    abstract, _ = init_state(config, model.param_shapes())
    return _restore(step_dir, abstract, model)


def _resume_payload(state: state_lib.TrainState) -> dict:
    return {"step": state.step, "trainable": state.trainable, "opt_state": state.opt_state, "ema": state.ema}


def _restore(step_dir: pathlib.Path, state: state_lib.TrainState, model) -> state_lib.TrainState:
    payload = checkpoints.restore_train_state(step_dir, _resume_payload(state))
    stored = tree_paths.flatten(params_io.restore_params(step_dir / "params", expected=model.param_shapes()))
    frozen = {p: jnp.asarray(stored[p], state.frozen[p].dtype) for p in state.frozen}
    return state_lib.TrainState(
        step=jnp.asarray(payload["step"], jnp.int32),
        trainable=jax.tree.map(jnp.asarray, payload["trainable"]),
        frozen=frozen,
        opt_state=jax.tree.map(jnp.asarray, payload["opt_state"]),
        ema=None if payload["ema"] is None else jax.tree.map(jnp.asarray, payload["ema"]),
    )


# --- the loop -----------------------------------------------------------------------------------------------


def _check_exp_dir(config: TrainConfig, *, resume: bool, overwrite: bool) -> tuple[pathlib.Path, bool]:
    """-> (the experiment directory, whether to replace what is there). Creates nothing: `_make_exp_dir`
    does once the run has started, so a failed start (missing norm stats, a bad checkpoint) leaves
    nothing that blocks its rerun. A directory in which nothing was trained (no checkpoint, no logged
    step: e.g. one an interrupted start left) is reused."""
    if not config.exp_name:
        raise UsageError("--exp-name is required (checkpoints go to <checkpoint_dir>/<config>/<exp_name>/)")
    exp_dir = checkpoints.experiment_dir(config.checkpoint_dir, config.name, config.exp_name)
    if resume and overwrite:
        raise UsageError("--resume and --overwrite are exclusive")
    if not exp_dir.exists() or resume:
        return exp_dir, False
    if not overwrite and not _nothing_trained(exp_dir):
        raise ExperimentExistsError(
            f"experiment directory {exp_dir} exists: pass --resume to continue it or --overwrite to replace it"
        )
    return exp_dir, True


def _nothing_trained(exp_dir: pathlib.Path) -> bool:
    metrics = exp_dir / "metrics.jsonl"
    return not checkpoints.saved_steps(exp_dir) and not (metrics.is_file() and metrics.stat().st_size)


def _make_exp_dir(exp_dir: pathlib.Path, *, replace: bool) -> None:
    if replace:
        shutil.rmtree(exp_dir)
    exp_dir.mkdir(parents=True, exist_ok=True)
    checkpoints.remove_partial_saves(exp_dir)


def make_source(config: TrainConfig):
    from priorvla_jax.training.sources import LeRobotBatches

    # Each host loads its own slice of the global batch.
    loader = dataclasses.replace(
        config.loader, seed=config.seed, host_index=jax.process_index(), host_count=jax.process_count()
    )
    return LeRobotBatches(config.data, loader, config_name=config.name)


def train(
    config: TrainConfig,
    *,
    source=None,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    fsdp_min_size: int = 2**20,
    stop_after: int | None = None,
    params: dict | None = None,
    devices=None,
) -> dict[str, Any]:
    """Runs (or continues) training; returns {"exp_dir", "step", "metrics": [per logged step], "state"}.

    source: an object with `batch_at(step)` (default: the config's LeRobot pipeline).
    stop_after: stop after this many steps of this call (to test resuming; the schedule is unchanged).
    params: initial parameters instead of the config's weight loader (tests).
    devices: the devices of the mesh (default all).
    fsdp_min_size: arrays with at least this many elements are sharded over the FSDP axis.
    """
    exp_dir, replace = _check_exp_dir(config, resume=resume, overwrite=overwrite)
    model = config.build_train_model()
    mesh = sharding.make_mesh(config.fsdp_devices, devices)
    owns_source = source is None
    source = make_source(config) if owns_source else source
    try:
        assets = {}
        stats = source.norm_stats_json()
        if stats is not None:
            assets[f"{config.data.resolved_asset_id()}/norm_stats.json"] = stats
        made = made_lib.for_run(config)  # each step folder says what it is and how to evaluate it
        done = checkpoints.saved_steps(exp_dir)
        abstract_state, tx = init_state(config, model.param_shapes())  # the structure to shard and restore into
        shardings = sharding.fsdp_sharding(abstract_state, mesh, fsdp_min_size)
        if resume and done:
            state = _restore(exp_dir / str(done[-1]), abstract_state, model)
        else:
            state, tx = init_state(config, initial_params(config, model) if params is None else params)
        state = jax.device_put(state, shardings)
        step_fn = jax.jit(
            make_train_step(config, model, tx),
            in_shardings=(shardings, sharding.batch_sharding(mesh)),
            out_shardings=(shardings, sharding.replicated(mesh)),
            donate_argnums=0,
        )
    except BaseException:
        if owns_source:
            source.close()
        raise
    # The data, the weights and the state are in place: the run starts, and only now gets its directory.
    _make_exp_dir(exp_dir, replace=replace)
    (exp_dir / "config.json").write_text(json.dumps(dataclasses.asdict(config), indent=2, default=str))
    selection = getattr(getattr(source, "loader", None), "selection", None)
    if selection is not None:
        selection.save(exp_dir / "episodes.json")

    start = int(state.step)
    end = config.num_train_steps if stop_after is None else min(config.num_train_steps, start + stop_after)
    logged: list[dict] = []
    wandb_run = _init_wandb(config) if config.wandb_enabled else None
    bar = _progress(start, config.num_train_steps, progress)
    t_last, steps_since = time.perf_counter(), 0
    batches = _host_batches(source, start, end, pipelined=config.pipelined_loop)
    try:
        with (exp_dir / "metrics.jsonl").open("a") as metrics_file:
            # Pipelined: the next batch is built (loader workers) and put on the device while the current
            # step runs, and metrics are read lagged by one step (only the finite flag) or at log and save
            # steps, so the Python loop never waits for a step it has just dispatched.
            next_batch = sharding.global_batch(next(batches), mesh) if start < end else None
            pending = None  # (step, metrics) of the last step whose finite flag is still unread
            for step in range(start, end):
                state, metrics = step_fn(state, next_batch)
                if step + 1 < end:
                    next_batch = sharding.global_batch(next(batches), mesh)
                if config.pipelined_loop and pending is not None:
                    _check_finite(*pending, exp_dir)
                pending = (step, metrics)
                done_steps = step + 1
                steps_since += 1
                log_now = done_steps % config.log_interval == 0 or done_steps == end
                save_now = done_steps % config.save_interval == 0 or done_steps == config.num_train_steps
                if not config.pipelined_loop or log_now or save_now:
                    _check_finite(*pending, exp_dir)
                    pending = None
                if log_now:
                    now = time.perf_counter()
                    record = {k: float(v) for k, v in jax.device_get(
                        {"loss": metrics["loss"], "grad_norm": metrics["grad_norm"], "lr": metrics["lr"]}).items()}
                    record = {"step": done_steps, **record, "steps_per_s": steps_since / max(now - t_last, 1e-9)}
                    t_last, steps_since = now, 0
                    metrics_file.write(json.dumps(record) + "\n")
                    metrics_file.flush()
                    logged.append(record)
                    if wandb_run is not None:
                        wandb_run.log(record, step=done_steps)
                    if bar is not None:
                        bar.set_postfix(loss=f"{record['loss']:.4f}", grad=f"{record['grad_norm']:.3f}",
                                        lr=f"{record['lr']:.2e}")
                if bar is not None:
                    bar.update(1)
                if save_now:
                    checkpoints.save(
                        exp_dir, done_steps, params=served_params(state), train_state=_resume_payload(state), assets=assets,
                        made=made,
                    )
                    checkpoints.apply_keep_policy(exp_dir, keep_period=config.keep_period, keep_from=config.keep_from)
            if pending is not None:
                _check_finite(*pending, exp_dir)
    finally:
        batches.close()
        if owns_source:
            source.close()
    if bar is not None:
        bar.close()
    if wandb_run is not None:
        wandb_run.finish()
    return {"exp_dir": exp_dir, "step": int(state.step), "metrics": logged, "state": state}


def _host_batches(source, start: int, end: int, *, pipelined: bool):
    """The host batches of steps start..end-1: the source's prefetching `iterate` (loader workers) when it
    has one and the loop is pipelined, else `batch_at` step by step. Both give the same (seed, step)-pure
    batches."""
    if pipelined and hasattr(source, "iterate"):
        return source.iterate(start, end - start)
    return (source.batch_at(step) for step in range(start, end))


def _check_finite(step: int, metrics: dict, exp_dir: pathlib.Path) -> None:
    """Reads the step's loss and gradient norm (waits for that step only) and stops on a non-finite one."""
    loss, grad_norm = (float(x) for x in jax.device_get((metrics["loss"], metrics["grad_norm"])))
    if not (math.isfinite(loss) and math.isfinite(grad_norm)):
        raise NonFiniteError(
            f"non-finite {'loss' if not math.isfinite(loss) else 'gradient norm'} at step {step} "
            f"(loss {loss}, grad norm {grad_norm}); stopped, the last checkpoint in {exp_dir} is intact"
        )


def _progress(start: int, total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=start, desc="train", unit="step", dynamic_ncols=True)


def _init_wandb(config: TrainConfig):
    try:
        import wandb
    except ImportError as err:
        raise ImportError("wandb_enabled=True but wandb is not installed (pip install wandb); it is optional") from err
    return wandb.init(project="priorvla-jax", name=f"{config.name}/{config.exp_name}", config=dataclasses.asdict(config))


# --- dry run ------------------------------------------------------------------------------------------------


def dry_run_report(config: TrainConfig) -> str:
    """Per reporting group: optimiser group, learning-rate multiplier, storage dtype and count; then the
    totals. Built with jax.eval_shape: nothing is allocated."""
    model = config.build_model()
    shapes = model.param_shapes()
    multipliers = dict(config.optimizer.lr_multipliers)
    counts = param_labels.count_by(config.model, shapes)
    lines = [f"config: {config.name}", f"  {'group':<24} {'optimiser group':<16} {'lr x':>5} {'dtype':>9} {'params':>15}"]
    for label, n in sorted(counts.items(), key=lambda kv: (kv[0].optimizer == "frozen", kv[0].report)):
        frozen = label.optimizer == "frozen"
        mult = "-" if frozen else f"{multipliers[label.optimizer]:g}"
        dtype = np.dtype(state_lib.FROZEN_DTYPE if frozen else state_lib.TRAINABLE_DTYPE).name
        lines.append(f"  {label.report:<24} {label.optimizer:<16} {mult:>5} {dtype:>9} {n:>15,}")
    total = sum(counts.values())
    trainable = sum(n for label, n in counts.items() if label.optimizer != "frozen")
    lines += [f"params total: {total}", f"params trainable: {trainable}"]
    return "\n".join(lines)
