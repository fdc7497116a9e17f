"""Speed: closed-loop evaluation episodes per minute, the loop before several-at-once against today's, side by
side in one process, on the shipped Meta-World base evaluated in process.

    python scripts/perf/evaluation.py                          # 8 episodes per path, N = 1, 2, 4, 8
    python scripts/perf/evaluation.py --num-envs 4 8 --episodes 16 --repeats 2

Paths, each on the same episodes (base tasks x Easy / Hard x validation seeds, as scripts/evaluate.py runs
them with the base's settings: k = 4, 112 px, cap 200):
  reference   one episode at a time, every env step renders the request (the loop before lockstep);
  lazy        one at a time, the env renders only the requests the policy is sent;
  lockstep N  N episodes at once, one batched policy call per round, rendering as lazy.
Every path sends each query's noise_seed(episode, query), so all run the same episodes: the script checks
that their records (success, steps, queries) are equal and prints episodes per minute and the ratio to
the reference. Paths are timed in turn, `--repeats` times (the machine is noisy; the median counts).
"""

from __future__ import annotations

import argparse
import statistics
import time

from priorvla_jax.serving.policy import Policy
from priorvla_jax.sim import benchmarks, rollout
from priorvla_jax.sim.evaluate import batched

BASE = "pretrained/pi05_mw_base"


class _Rendering:
    """The env as the loop before lockstep used it: every step renders its request."""

    def __init__(self, env):
        self.env = env

    def __getattr__(self, name):
        return getattr(self.env, name)

    def step(self, action, observe=True):
        return self.env.step(action, observe=True)


def _specs(bench, episodes: int) -> list[rollout.EpisodeSpec]:
    cells = [(t, m) for t in bench.base_tasks[:4] for m in ("easy", "hard")]
    seeds = range(5000, 5000 + -(-episodes // len(cells)))
    out = [rollout.EpisodeSpec(key=(t, m, s), env_key=(t, m), task=t, mode=m, seed=s)
           for s in seeds for t, m in cells]
    return out[:episodes]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=8, help="episodes per path and repeat")
    parser.add_argument("--num-envs", type=int, nargs="+", default=[2, 4, 8], help="lockstep widths N to time")
    parser.add_argument("--repeats", type=int, default=1, help="rounds of every path, timed in turn")
    args = parser.parse_args()

    bench = benchmarks.get("metaworld")
    defaults = bench.defaults
    policy = Policy.from_checkpoint("pi05_mw_base", BASE, param_dtype="float32",
                                    batch_sizes=tuple(sorted({1, *args.num_envs})))
    policy.warmup()
    specs = _specs(bench, args.episodes)

    def make_env(key, eager):
        env = bench.make_env(*key, "eval", tuple(defaults["cameras"]), defaults["height"], defaults["width"],
                             defaults["max_steps"], None)
        return _Rendering(env) if eager else env

    paths = {"reference": (1, True), "lazy": (1, False), **{f"lockstep {n}": (n, False) for n in args.num_envs}}
    seconds: dict[str, list[float]] = {p: [] for p in paths}
    records: dict[str, dict] = {}
    for _ in range(args.repeats):
        for name, (n, eager) in paths.items():
            done: dict = {}
            start = time.perf_counter()
            rollout.run_episodes(specs, lambda key, e=eager: make_env(key, e), batched(policy), n,
                                 lambda spec, record, frames, out=done: out.__setitem__(spec.key, record),
                                 k=defaults["execute_steps"], action_dim=bench.action_dim, noise_seeds=True)
            seconds[name].append(time.perf_counter() - start)
            records[name] = {key: (r["success"], r["steps"], r["queries"]) for key, r in done.items()}
            print(f"{name}: {len(specs)} episodes in {seconds[name][-1]:.1f} s", flush=True)
    ref = statistics.median(seconds["reference"])
    steps = sum(s for _, s, _ in records["reference"].values())
    print(f"\n{len(specs)} episodes ({steps} env steps, {sum(r[0] for r in records['reference'].values())} "
          f"successes), median of {args.repeats}:")
    for name in paths:
        t = statistics.median(seconds[name])
        same = records[name] == records["reference"]
        successes = sum(r[0] for r in records[name].values())
        print(f"  {name:>12s}: {60 * len(specs) / t:6.1f} episodes/min  {ref / t:5.2f}x  successes {successes}  "
              f"same records: {same}")
        for key in sorted(k for k in records[name] if records[name][k] != records["reference"][k]):
            print(f"{'':16s}{'/'.join(map(str, key))}: (success, steps, queries) {records[name][key]}, "
                  f"reference {records['reference'][key]}")


if __name__ == "__main__":
    from priorvla_jax.training.host_memory import reexec_with_huge_pages

    reexec_with_huge_pages()
    main()
