"""Random (non-degenerate) parameters and checkpoint directories for tests, demos and speed measurements.

    python -m priorvla_jax.tiny_checkpoint --config priorvla_tiny --out /tmp/ckpt_tiny

(The tests and scripts/perf/serving.py import it as `priorvla_jax.tiny_checkpoint`. It sits at the package's
top, beside summary.py and grid.py, because it reaches across the subpackages: it reads a training config to
build the model and the policy, and writes params (models) and norm stats (data).)

Layout (what training writes and `Policy.from_checkpoint` reads):
    <out>/params/                           Orbax `{"params": tree}` (openpi's layout)
    <out>/assets/<asset_id>/norm_stats.json openpi's format, for the policy's state/action dims
"""

from __future__ import annotations

import pathlib

import numpy as np

from priorvla_jax.data.normalize import NormStats, norm_stats_path, save_norm_stats
from priorvla_jax.models import params_io, tree_paths


def nondegenerate(params, seed: int):
    """A copy of `params` (numpy leaves) with every constant leaf redrawn from `seed`.

    openpi initialises several parameters to constants (adaRMS modulation kernels and the SigLIP head to
    zero, norm scales to 0 or 1, biases to 0), so a fresh model has zero gates and identical image tokens:
    gradient and mask tests on it could pass vacuously. The constant leaves are redrawn the way the openpi
    fixture was made: kernels N(0, 1/fan_in), biases N(0, 0.05^2), scales c + N(0, 0.1^2).
    """
    rng = np.random.default_rng([seed, 2024])
    out = {}
    for path, x in sorted(tree_paths.flatten(params).items()):
        x = np.asarray(x)
        flat = x.reshape(-1)
        if x.size > 1 and np.any(flat != flat[0]):
            out[path] = x
            continue
        name = path.split("/")[-1]
        noise = rng.standard_normal(x.shape)
        if name == "kernel" and x.ndim >= 2:
            new = noise / np.sqrt(x.shape[-2])
        elif name == "bias":
            new = 0.05 * noise
        else:  # scales (LayerNorm 1, Gemma RMSNorm 0) and anything else constant
            new = x.astype(np.float64) + 0.1 * noise
        out[path] = new.astype(x.dtype)
    return tree_paths.unflatten(out)


def random_norm_stats(state_dim: int, action_dim: int, seed: int = 0) -> dict[str, NormStats]:
    rng = np.random.default_rng([seed, 7])

    def one(dim: int) -> NormStats:
        mean = rng.normal(0.0, 0.3, dim)
        std = rng.uniform(0.5, 1.5, dim)
        return NormStats(mean=mean, std=std, q01=mean - 2 * std, q99=mean + 2 * std)

    return {"state": one(state_dim), "actions": one(action_dim)}


def write_random_checkpoint(config_name: str, out_dir: str | pathlib.Path, seed: int = 0) -> pathlib.Path:
    """Random init of `config_name`'s model (constant leaves redrawn) + random norm stats, in `out_dir`."""
    import jax

    from priorvla_jax.training.config import get_config

    out_dir = pathlib.Path(out_dir).expanduser().resolve()
    config = get_config(config_name)
    model = config.build_model()
    params = nondegenerate(jax.jit(model.init)(jax.random.key(seed)), seed)
    params_io.save_params(out_dir / "params", params)
    write_random_norm_stats(config_name, out_dir, seed)
    return out_dir


def write_random_norm_stats(config_name: str, out_dir: str | pathlib.Path, seed: int = 0) -> pathlib.Path:
    """`<out_dir>/assets/<asset_id>/norm_stats.json` for the config's policy dims. Configs that share a model
    (priorvla_tiny, priorvla_tiny_libero, priorvla_tiny_droid) can share one params/ with several assets."""
    from priorvla_jax.training.config import get_config

    data = get_config(config_name).data
    policy = data.make_policy()
    return save_norm_stats(
        norm_stats_path(pathlib.Path(out_dir) / "assets", data.resolved_asset_id()),
        random_norm_stats(policy.state_dim, policy.action_dim, seed),
    )


def main(config: str, out: str, seed: int = 0, also_stats_for: tuple[str, ...] = ()) -> None:
    """Writes a random checkpoint of a config.

    Args:
      config: the registered config whose model to initialise.
      out: the checkpoint directory to write (params/ and assets/).
      seed: init and norm-stats seed.
      also_stats_for: also write norm stats for these configs (same model, other embodiments).
    """
    print(write_random_checkpoint(config, out, seed))
    for name in also_stats_for:
        print(write_random_norm_stats(name, out, seed))


if __name__ == "__main__":
    from priorvla_jax.errors import run_cli

    run_cli(main, prog="python -m priorvla_jax.tiny_checkpoint")
