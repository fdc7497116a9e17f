"""Writes a random (non-degenerate) checkpoint directory for a config, for tests, demos and benchmarks.

    python -m priorvla_jax.serving.tiny_checkpoint --config priorvla_tiny --out /tmp/ckpt_tiny

Layout (what training writes and `Policy.from_checkpoint` reads):
    <out>/params/                           Orbax `{"params": tree}` (openpi's layout)
    <out>/assets/<asset_id>/norm_stats.json openpi's format, for the policy's state/action dims
"""

from __future__ import annotations

import argparse
import pathlib

import numpy as np

from priorvla_jax.data.normalize import NormStats, norm_stats_path, save_norm_stats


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

    from priorvla_jax.models import checkpoint, init_utils
    from priorvla_jax.training.config import get_config

    out_dir = pathlib.Path(out_dir).expanduser().resolve()
    config = get_config(config_name)
    model = config.build_model()
    params = init_utils.nondegenerate(jax.jit(model.init)(jax.random.key(seed)), seed)
    checkpoint.save_params(out_dir / "params", params)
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


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--config", required=True)
    parser.add_argument("--out", required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--also-stats-for", nargs="*", default=(), metavar="CONFIG",
        help="also write norm stats for these configs (same model, other embodiments)",
    )
    args = parser.parse_args(argv)
    print(write_random_checkpoint(args.config, args.out, args.seed))
    for name in args.also_stats_for:
        print(write_random_norm_stats(name, args.out, args.seed))


if __name__ == "__main__":
    main()
