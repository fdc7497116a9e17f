"""Success rate of the scripted experts (no rendering), per task x mode, with 95% Wilson intervals.

    python scripts/aloha/expert_success.py --num-seeds 50
    python scripts/aloha/expert_success.py --modes hard --pool eval --start-seed 10000
    python scripts/aloha/expert_success.py --noise 0.02          # noise-injected demos (as pretraining records them)
    python scripts/aloha/expert_success.py --noise 0.01 --window-noise 0.03   # and more in the free-motion windows
"""

from __future__ import annotations

import time


def main(
    tasks: tuple[str, ...] = ("transfer_cube", "insertion", "transfer_cube_mirrored"),
    modes: tuple[str, ...] = ("easy", "hard"),
    pool: str = "train",
    num_seeds: int = 50,
    start_seed: int = 0,
    noise: float = 0.0,
    window_noise: float = 0.0,
    max_steps: int | None = None,
) -> None:
    """Success rate of the scripted experts (no rendering), per task x mode, with 95% Wilson intervals.

    Args:
        tasks: which tasks.
        modes: which scene modes.
        pool: Hard's appearance pool.
        num_seeds: consecutive seeds per task x mode.
        start_seed: the first seed.
        noise: arm-joint noise (rad) added to the executed commands (experts.run_expert).
        window_noise: the noise (rad) in the tasks' free-motion windows (experts.NOISE_WINDOWS).
        max_steps: episode length (default: the env's, 400).
    """
    from priorvla_jax.sim import stats
    from priorvla_jax.sim.aloha import env as env_lib
    from priorvla_jax.sim.aloha import experts, scenes

    for task in tasks:
        for mode in modes:
            env = env_lib.AlohaSimEnv(env_lib.SimConfig(task=task, cameras=(), scene=scenes.SceneConfig(mode=mode, pool=pool),
                                                        max_steps=max_steps or env_lib.MAX_STEPS))
            t0, failed = time.perf_counter(), []
            for seed in range(start_seed, start_seed + num_seeds):
                ep = experts.run_expert(env, seed, noise=noise, window_noise=window_noise)
                if not ep.success:
                    failed.append(f"{seed} (reward {ep.max_reward})")
            env.close()
            ok = num_seeds - len(failed)
            lo, hi = stats.wilson_interval(ok, num_seeds)
            print(f"{task:14s} {mode:4s} {ok}/{num_seeds} = {ok / num_seeds:.0%} [{lo:.2f}, {hi:.2f}]  "
                  f"{(time.perf_counter() - t0) / num_seeds:.2f} s/episode  failed: {', '.join(failed) or '-'}")


if __name__ == "__main__":
    from priorvla_jax.errors import run_cli

    run_cli(main, prog="aloha/expert_success.py")
