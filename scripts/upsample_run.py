"""Continue a training run at a higher image resolution on the same patch grid (e.g. 56x56 / patch 14 ->
112x112 / patch 28): converts the run's checkpoint into a new experiment that `train.py` / the pretraining
script resumes with the new config.

    python scripts/upsample_run.py --config pi05_sim_base --src checkpoints/pi05_sim_base/pretrain_56 \
        --dst-exp-name pretrain

`--config` is the config to continue with (its model has the new resolution and patch size). Every array of
the stored training state keeps its value except SigLIP's patch-embedding kernel (the live weights, the EMA
and Adam's first moment: `siglip.upsample_patch_embedding`; Adam's second moment: the same with power 2),
so the step, the schedule, the data order and the optimiser state carry on. The position embedding is
unchanged because the patch grid is.
"""

from __future__ import annotations

import json
import pathlib
import shutil

import jax
import numpy as np
import orbax.checkpoint as ocp

from priorvla_jax.models import params_io, siglip, tree_paths
from priorvla_jax.training import checkpoints, trainer
from priorvla_jax.training import config as config_lib

EMBEDDING = "PaliGemma/img/embedding/kernel"


def _factor(old: tuple, new: tuple, where: str) -> int:
    if len(old) != 4 or len(new) != 4 or new[0] % old[0] or old[2:] != new[2:]:
        raise ValueError(f"{where}: cannot upsample a patch embedding of shape {old} to {new}")
    return new[0] // old[0]


def convert(cfg: config_lib.TrainConfig, src: pathlib.Path, dst_exp_name: str, step: int | None = None) -> pathlib.Path:
    """Writes <cfg.checkpoint_dir>/<cfg.name>/<dst_exp_name>/<step>/ from run `src`; returns that folder."""
    config_name = cfg.name
    steps = checkpoints.saved_steps(src)
    if not steps:
        raise FileNotFoundError(f"no checkpoint (a <step>/train_state folder) in {src}")
    step = steps[-1] if step is None else step
    step_dir = src / str(step)
    model = cfg.build_model()
    state, _ = trainer.init_state(cfg, model.param_shapes())  # abstract: the new config's structure
    target = trainer._resume_payload(state)
    paths_and_leaves, _ = jax.tree_util.tree_flatten_with_path(target)

    with ocp.PyTreeCheckpointer() as ckptr:
        stored = ckptr.restore((step_dir / "train_state").resolve())
    stored = [np.asarray(stored[k]) for k in sorted(stored)]
    if len(stored) != len(paths_and_leaves):
        raise ValueError(f"{step_dir}: {len(stored)} stored arrays, {config_name} has {len(paths_and_leaves)}")
    leaves, converted = [], []
    for (path, want), got in zip(paths_and_leaves, stored):
        name = jax.tree_util.keystr(path)
        if tuple(got.shape) == tuple(want.shape):
            leaves.append(got)
            continue
        if EMBEDDING not in name:
            raise ValueError(f"{step_dir}: {name} has shape {got.shape}, {config_name} wants {want.shape}; only "
                             f"the patch embedding ({EMBEDDING}) may change")
        power = 2 if ".nu" in name else 1
        leaves.append(siglip.upsample_patch_embedding(got, _factor(got.shape, want.shape, name), power=power))
        converted.append(f"{name} {got.shape} -> {want.shape}" + (" (second moment)" if power == 2 else ""))

    params = tree_paths.flatten(params_io.restore_params(step_dir / "params"))
    expected = tree_paths.flatten(model.param_shapes())
    want = tuple(expected[EMBEDDING].shape)
    params[EMBEDDING] = siglip.upsample_patch_embedding(params[EMBEDDING], _factor(params[EMBEDDING].shape, want, EMBEDDING))
    assets = {str(p.relative_to(step_dir / "assets")): p.read_text() for p in (step_dir / "assets").rglob("*") if p.is_file()}

    dst = checkpoints.experiment_dir(cfg.checkpoint_dir, cfg.name, dst_exp_name)
    if checkpoints.saved_steps(dst):
        raise FileExistsError(f"{dst} already holds checkpoints; choose another --dst-exp-name")
    out = checkpoints.save(dst, step, params=tree_paths.unflatten(params), train_state=leaves, assets=assets)
    for name in ("episodes.json", "metrics.jsonl"):
        if (src / name).is_file():
            shutil.copy(src / name, dst / name)
    (dst / "upsampled_from.json").write_text(json.dumps({"src": str(src / str(step)), "config": config_name,
                                                          "converted": converted}, indent=1))
    return out


def main(config: str, src: str, dst_exp_name: str, step: int | None = None) -> None:
    """Continues a training run at a higher image resolution on the same patch grid (e.g. 56/14 -> 112/28).

    Args:
        config: the config to continue with (new resolution / patch size).
        src: the run folder holding <step>/ checkpoints (e.g. checkpoints/pi05_sim_base/pretrain_56).
        dst_exp_name: experiment name of the converted run under <checkpoint_dir>/<config>/.
        step: which checkpoint (default: the latest).
    """
    out = convert(config_lib.get_config(config), pathlib.Path(src).expanduser().resolve(), dst_exp_name, step)
    print(f"wrote {out}; resume with the same config and --exp-name {dst_exp_name}")


if __name__ == "__main__":
    from priorvla_jax.errors import run_cli

    run_cli(main, prog="upsample_run.py")
