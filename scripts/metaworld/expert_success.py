"""Success rate of Meta-World's scripted policies through `MetaWorldEnv` (no rendering), per task, with 95%
Wilson intervals and the mean steps to the first success; writes a JSON table.

Hard scenes change appearance only (tests/sim/metaworld/test_env.py checks that Easy and Hard run the same
physics), so without cameras the experts' success is the same in every mode and pool; run it once.

    python scripts/metaworld/expert_success.py --num-seeds 50 --out docs/metaworld_expert_success.json
    python scripts/metaworld/expert_success.py --tasks drawer-open door-open --noise 0.1
"""

from __future__ import annotations

import json
import pathlib
import time


def main(
    tasks: tuple[str, ...] | None = None,
    num_seeds: int = 50,
    start_seed: int = 0,
    noise: float = 0.0,
    max_steps: int = 500,
    out: str | None = None,
) -> None:
    """Args:
    tasks: Meta-World task names (without "-v3"); default: all 50.
    num_seeds: consecutive seeds per task.
    start_seed: the first seed.
    noise: std of the Gaussian noise on the executed hand motion (experts.run_expert).
    max_steps: episode cap (Meta-World's is 500; evaluations use 200).
    out: also write the table as JSON here.
    """
    from priorvla_jax.sim import stats
    from priorvla_jax.sim.metaworld import env as env_lib
    from priorvla_jax.sim.metaworld import experts
    from priorvla_jax.sim.metaworld import tasks as mw_tasks

    rows = []
    for task in tasks or mw_tasks.all_tasks():
        env = env_lib.MetaWorldEnv(env_lib.MetaWorldConfig(task=task, cameras=(), max_steps=max_steps))
        t0, steps, ok = time.perf_counter(), [], 0
        for seed in range(start_seed, start_seed + num_seeds):
            ep = experts.run_expert(env, seed, noise=noise, extra_steps=0)
            ok += ep.success
            if ep.success:
                steps.append(len(ep.actions))
        env.close()
        lo, hi = stats.wilson_interval(ok, num_seeds)
        row = {"task": task, "group": mw_tasks.group(task), "n": num_seeds, "successes": ok, "rate": ok / num_seeds,
               "wilson_low": lo, "wilson_high": hi, "mean_steps": round(sum(steps) / len(steps), 1) if steps else None,
               "max_steps_to_success": max(steps) if steps else None}
        rows.append(row)
        print(f"{task:28s} {row['group']:9s} {ok:2d}/{num_seeds} = {ok / num_seeds:4.0%} [{lo:.2f}, {hi:.2f}]  "
              f"mean steps {row['mean_steps']}  ({(time.perf_counter() - t0) / num_seeds:.2f} s/episode)", flush=True)
    if out:
        pathlib.Path(out).write_text(json.dumps({"seeds": [start_seed, start_seed + num_seeds - 1], "noise": noise,
                                                 "max_steps": max_steps, "rows": rows}, indent=1) + "\n")


if __name__ == "__main__":
    from priorvla_jax.errors import run_cli

    run_cli(main, prog="metaworld/expert_success.py")
