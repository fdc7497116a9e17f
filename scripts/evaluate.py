"""Closed-loop evaluation of a served policy in a simulated benchmark: ALOHA (TransferCube / Insertion, the
default) or Meta-World (`--benchmark metaworld`), Easy and Hard (eval pool).

Start a policy server (ours or any speaking openpi's websocket protocol), then e.g.

    python scripts/evaluate.py --host 127.0.0.1 --port 8000 --out-dir eval/priorvla --seeds 10000 10001 10002 \
        --save-videos
    python scripts/evaluate.py --benchmark metaworld --checkpoint pretrained/pi05_mw_base --out-dir eval/mw_base

The evaluation settings (actions executed per query, ensembling, image size, cameras, episode cap) come from
the policy (its made.json, which our server sends in its metadata) unless given; tasks default to the
shipped base's.

or evaluate a checkpoint in this process, no server (e.g. the base on train-pool validation seeds):

    python scripts/evaluate.py --checkpoint pretrained/pi05_sim_base --policy-config pi05_sim_base \
        --out-dir eval/val_base --tasks transfer_cube --modes hard --hard-pool train --seeds 5000 5001 5002 \
        --execute-steps 10 --temporal-ensemble 0.01 --height 112 --width 112

Resumable: rerun the same command and finished episodes are skipped. See docs/aloha.md.
"""

from __future__ import annotations

from priorvla_jax.sim.evaluate import EvalConfig, evaluate


def main(config: EvalConfig) -> None:
    results = evaluate(config)
    ladder = len(results["summary"][0]["reached"]) > 1 if results["summary"] else False
    for row in results["summary"]:
        extra = (f"  reached reward 1/2/3: {'/'.join(str(row['reached'][r]) for r in '123')}" if ladder else "")
        print(f"{row['task']:>26s} {row['mode']:>5s}: {row['successes']:3d}/{row['n']:<3d} = {row['rate']:6.1%} "
              f"[{row['wilson_low']:.1%}, {row['wilson_high']:.1%}]{extra}")
    for row in results.get("groups", []):
        print(f"{'group ' + row['group']:>26s} {row['mode']:>5s}: {row['successes']:3d}/{row['n']:<3d} = "
              f"{row['rate']:6.1%} [{row['wilson_low']:.1%}, {row['wilson_high']:.1%}] ({len(row['tasks'])} tasks)")
    print(f"results in {config.out_dir}")


if __name__ == "__main__":
    from priorvla_jax.errors import run_cli
    from priorvla_jax.training.host_memory import reexec_with_huge_pages

    reexec_with_huge_pages()
    run_cli(EvalConfig, prog="evaluate.py", then=main)
