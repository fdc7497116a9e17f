"""Closed-loop evaluation of a served policy in simulated ALOHA (TransferCube / Insertion, Easy / Hard-eval).

Start a policy server (ours or any speaking openpi's websocket protocol), then e.g.

    python scripts/evaluate.py --host 127.0.0.1 --port 8000 --out-dir eval/priorvla --execute-steps 15 \
        --seeds 10000 10001 10002 --save-videos

Resumable: rerun the same command and finished episodes are skipped. See docs/sim.md.
"""

from __future__ import annotations

from priorvla_jax.sim.evaluate import EvalConfig, evaluate


def main(config: EvalConfig) -> None:
    results = evaluate(config)
    for row in results["summary"]:
        print(f"{row['task']:>14s} {row['mode']:>5s}: {row['successes']:3d}/{row['n']:<3d} = {row['rate']:6.1%} "
              f"[{row['wilson_low']:.1%}, {row['wilson_high']:.1%}]  reached reward 1/2/3: "
              f"{'/'.join(str(row['reached'][r]) for r in '123')}")
    print(f"results in {config.out_dir}")


if __name__ == "__main__":
    import tyro

    main(tyro.cli(EvalConfig))
