"""Training checkpoints: `<checkpoint_dir>/<config>/<exp>/<step>/` holding

- `params/`      `{"params": tree}` in openpi's layout (the EMA weights when EMA is on): what is served;
- `train_state/` what resuming needs besides params: step, live trainable weights, optimiser state, EMA;
- `assets/<asset_id>/norm_stats.json` the normalisation the weights were trained with.

A step is written into `<exp>/.tmp-<step>/` and renamed to `<step>/` only when complete (rename is atomic),
so a crash mid-save never leaves a directory that looks like a checkpoint; leftovers are removed on start.
"""

from __future__ import annotations

import json
import pathlib
import shutil

import jax
import numpy as np
import orbax.checkpoint as ocp

from priorvla_jax.models import params_io

_TMP_PREFIX = ".tmp-"


def experiment_dir(checkpoint_dir: str, config_name: str, exp_name: str) -> pathlib.Path:
    return pathlib.Path(checkpoint_dir).expanduser().resolve() / config_name / exp_name


def saved_steps(exp_dir: pathlib.Path) -> list[int]:
    if not exp_dir.is_dir():
        return []
    return sorted(int(p.name) for p in exp_dir.iterdir() if p.is_dir() and p.name.isdigit() and (p / "train_state").is_dir())


def remove_partial_saves(exp_dir: pathlib.Path) -> None:
    for p in exp_dir.glob(_TMP_PREFIX + "*"):
        shutil.rmtree(p, ignore_errors=True)


def _to_numpy(tree):
    return jax.tree.map(lambda x: np.asarray(jax.device_get(x)), tree)


def save(exp_dir: pathlib.Path, step: int, *, params: dict, train_state: dict, assets: dict[str, str],
         made: dict | None = None) -> pathlib.Path:
    """params: the nested tree to serve; train_state: a pytree; assets: {relative path: text}; made: what the
    step folder says of itself (training/made.py), written as its made.json."""
    final = exp_dir / str(step)
    tmp = exp_dir / f"{_TMP_PREFIX}{step}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    params_io.save_params(tmp / "params", _to_numpy(params))
    leaves = _to_numpy(jax.tree.leaves(train_state))
    with ocp.PyTreeCheckpointer() as ckptr:
        ckptr.save(tmp / "train_state", {f"{i:05d}": leaf for i, leaf in enumerate(leaves)})
    for rel, text in assets.items():
        path = tmp / "assets" / rel
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    if made is not None:
        (tmp / "made.json").write_text(json.dumps(made, indent=1) + "\n")
    if final.exists():
        shutil.rmtree(final)
    tmp.rename(final)
    return final


def restore_train_state(step_dir: pathlib.Path, target):
    """Restores train_state/ into the structure of `target` (a pytree of arrays or ShapeDtypeStructs)."""
    target_leaves, treedef = jax.tree.flatten(target)
    with ocp.PyTreeCheckpointer() as ckptr:
        path = (step_dir / "train_state").resolve()
        meta = ckptr.metadata(path).item_metadata
        if len(meta) != len(target_leaves):
            raise ValueError(
                f"{path}: {len(meta)} stored arrays, but this config's training state has {len(target_leaves)}: "
                "was the checkpoint written by a different config?"
            )
        item = {k: meta[k] for k in sorted(meta)}
        restore_args = jax.tree.map(lambda _: ocp.RestoreArgs(restore_type=np.ndarray), item)
        stored = ckptr.restore(path, ocp.args.PyTreeRestore(item=item, restore_args=restore_args))
    leaves = [stored[k] for k in sorted(stored)]
    for i, (got, want) in enumerate(zip(leaves, target_leaves, strict=True)):
        if tuple(got.shape) != tuple(want.shape):
            raise ValueError(f"{path}: training-state array {i} has shape {got.shape}, expected {want.shape}")
    return jax.tree.unflatten(treedef, [np.asarray(x).astype(w.dtype) for x, w in zip(leaves, target_leaves)])


def apply_keep_policy(exp_dir: pathlib.Path, *, keep_period: int | None, keep_from: int = 0) -> list[int]:
    """Deletes all but the latest checkpoint, except steps >= keep_from that are multiples of keep_period.
    Returns the deleted steps."""
    steps = saved_steps(exp_dir)
    deleted = []
    for s in steps[:-1]:
        keep = keep_period is not None and s >= keep_from and s % keep_period == 0
        if not keep:
            shutil.rmtree(exp_dir / str(s))
            deleted.append(s)
    return deleted
