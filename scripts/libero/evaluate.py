"""Closed-loop LIBERO / LIBERO-PRO evaluation of a served policy by openpi's LIBERO protocol
(`priorvla_jax.sim.libero.evaluate`; its LiberoEvalConfig fields are the flags).

Start a policy server (ours with a LIBERO config, or openpi's), then e.g.

    python scripts/libero/evaluate.py --suite libero_spatial --num-trials 50 --port 8000 --out-dir eval/libero_spatial
    python scripts/libero/evaluate.py --suite libero_object_swap --tasks 0 1 2 --num-trials 10 --save-videos

Resumable: rerun the same command and finished episodes are skipped. See docs/libero.md.
"""

from __future__ import annotations

from priorvla_jax.sim.libero.evaluate import LiberoEvalConfig, evaluate


def main(config: LiberoEvalConfig) -> None:
    results = evaluate(config)
    for row in results["summary"]:
        print(f"task {row['task_id']:2d}: {row['successes']:3d}/{row['n']:<3d} = {row['rate']:6.1%} "
              f"[{row['wilson_low']:.1%}, {row['wilson_high']:.1%}]  {row['prompt']}")
    if results["suite"]:
        s = results["suite"]
        print(f"{config.suite}: {s['successes']}/{s['n']} = {s['rate']:.1%} [{s['wilson_low']:.1%}, "
              f"{s['wilson_high']:.1%}]")
    print(f"results in {config.out_dir}")


if __name__ == "__main__":
    from priorvla_jax.errors import run_cli

    run_cli(LiberoEvalConfig, prog="libero/evaluate.py", then=main)
