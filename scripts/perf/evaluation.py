"""Speed: closed-loop evaluation episodes per minute, the loop before issue 44 against today's, side by side in
one process, on the shipped Meta-World base evaluated in process.

    python scripts/perf/evaluation.py                          # 16 episodes per path, N = 2, 3
    python scripts/perf/evaluation.py --num-envs 2 --episodes 32 --repeats 3
    python scripts/perf/evaluation.py --components             # one query's parts, a Hard reset's

Paths, each on the same episodes (a base task x Easy / Hard x validation seeds, in evaluate.py's order, with
the base's settings: k = 4, 112 px, cap 200):
  reference  one episode at a time as before: every env step renders the request, and every recompiled
             (Hard) model gets a fresh GL context (renderers.Renderers.bind replaced by a new context);
  lazy       one at a time, the env renders only the requests the policy is sent, a Hard model's meshes
             and textures are uploaded into the env's one GL context;
  workers N  N episodes at once, each env in a worker process, rendering as lazy, the policy asked one
             request at a time in this process (evaluate.py's num_envs).
Every path sends each query's noise_seed(episode, query): the script checks that their records (success,
steps, queries) are the reference's, and prints episodes per minute and the ratio to the reference. Paths
are timed in turn, `--repeats` times (the machine is noisy; the median counts).
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import statistics
import time

import numpy as np

from priorvla_jax.serving.policy import Policy
from priorvla_jax.sim import benchmarks, rollout
from priorvla_jax.sim.evaluate import EvalConfig, env_for
from priorvla_jax.sim.renderers import Renderers

BASE = "pretrained/pi05_mw_base"


@contextlib.contextmanager
def _fresh_contexts():
    """Renderers.bind as the code before did it: a new GL context for every model."""
    bind = Renderers.bind

    def fresh(self, model):
        import mujoco  # after priorvla_jax.sim chose the GL backend

        if self._context is not None:
            self._context.free()
            self._context = None
        self._gl.free()
        self._gl = mujoco.GLContext(max(self.width, 1), max(self.height, 1))
        self._gl.make_current()
        bind(self, model)

    Renderers.bind = fresh
    try:
        yield
    finally:
        Renderers.bind = bind


def _specs(bench, episodes: int) -> list[rollout.EpisodeSpec]:
    """A base task's Easy and Hard episodes on validation seeds, in evaluate.py's order (task, mode, seed): one
    cell of an evaluation, whose 10-50 seeds share an env."""
    per_mode = -(-episodes // 2)
    return [rollout.EpisodeSpec(key=(t, m, s), env_key=(t, m), task=t, mode=m, seed=s)
            for t in bench.base_tasks[:1] for m in ("easy", "hard") for s in range(5000, 5000 + per_mode)][:episodes]


def _median_ms(fn, n: int) -> float:
    times = []
    for _ in range(n):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * statistics.median(times)


def components(policy, config: EvalConfig, task: str) -> None:
    """Median times of a query's parts (the policy, one env step without a render, the request's render)
    and of a Hard reset with the env's one GL context and with a fresh one per model (the code before)."""
    env = config.env(task, "easy")
    obs = env.reset(5000)
    parts = {"policy (batch 1)": _median_ms(lambda: policy.infer({**obs, "noise_seed": 0}), 40),
             "env step, nothing rendered": _median_ms(lambda: env.step(np.zeros(4), observe=False), 40),
             "the request's render": _median_ms(env.observation, 40)}
    env.close()
    hard = config.env(task, "hard")
    hard.reset(4999)  # the env's first reset builds Meta-World's task
    seeds = iter(range(5000, 5100))
    parts["Hard reset, one context"] = _median_ms(lambda: hard.reset(next(seeds)), 8)
    with _fresh_contexts():
        parts["Hard reset, a fresh context"] = _median_ms(lambda: hard.reset(next(seeds)), 8)
    hard.close()
    for name, ms in parts.items():
        print(f"  {name:>28s}: {ms:6.1f} ms")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=16, help="episodes per path and repeat")
    parser.add_argument("--num-envs", type=int, nargs="+", default=[2, 3], help="worker counts N to time")
    parser.add_argument("--repeats", type=int, default=1, help="rounds of every path, timed in turn")
    parser.add_argument("--components", action="store_true", help="time one query's parts instead")
    args = parser.parse_args()

    bench = benchmarks.get("metaworld")
    d = bench.defaults
    config = EvalConfig(benchmark="metaworld", tasks=bench.base_tasks, policy_config="pi05_mw_base",
                        execute_steps=d["execute_steps"], max_steps=d["max_steps"], height=d["height"],
                        width=d["width"], cameras=tuple(d["cameras"])).resolved()
    policy = Policy.from_checkpoint("pi05_mw_base", BASE, param_dtype="float32")
    policy.warmup()
    if args.components:
        components(policy, config, bench.base_tasks[0])
        return
    specs = _specs(bench, args.episodes)
    paths = {"reference": 1, "lazy": 1, **{f"workers {n}": n for n in args.num_envs}}  # -> num_envs
    seconds: dict[str, list[float]] = {p: [] for p in paths}
    records: dict[str, dict] = {}
    for _ in range(args.repeats):
        for name, n in paths.items():
            done: dict = {}
            start = time.perf_counter()
            reference = name == "reference"
            with _fresh_contexts() if reference else contextlib.nullcontext():
                rollout.run_episodes(specs, functools.partial(env_for, config), policy.infer, n,
                                     lambda spec, record, frames, out=done: out.__setitem__(spec.key, record),
                                     k=config.execute_steps, action_dim=bench.action_dim, noise_seeds=True,
                                     observe_every_step=reference)
            seconds[name].append(time.perf_counter() - start)
            records[name] = {key: (r["success"], r["steps"], r["queries"]) for key, r in done.items()}
            print(f"{name}: {len(specs)} episodes in {seconds[name][-1]:.1f} s", flush=True)
    ref = statistics.median(seconds["reference"])
    steps = sum(s for _, s, _ in records["reference"].values())
    print(f"\n{len(specs)} episodes ({steps} env steps, {sum(r[0] for r in records['reference'].values())} "
          f"successes), median of {args.repeats} (worker start-up included):")
    for name in paths:
        t = statistics.median(seconds[name])
        same = records[name] == records["reference"]
        print(f"  {name:>10s}: {60 * len(specs) / t:6.1f} episodes/min  {ref / t:5.2f}x  same records: {same}")
        for key in sorted(k for k in records[name] if records[name][k] != records["reference"][k]):
            print(f"{'':14s}{'/'.join(map(str, key))}: (success, steps, queries) {records[name][key]}, "
                  f"reference {records['reference'][key]}")


if __name__ == "__main__":
    from priorvla_jax.training.host_memory import reexec_with_huge_pages

    reexec_with_huge_pages()
    main()
