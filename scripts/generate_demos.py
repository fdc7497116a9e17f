"""Scripted-expert demos for gym-aloha's TransferCube / Insertion as one LeRobot v3.0 dataset
(`priorvla_jax.sim.demos`): successful episodes only, resumable through `<root>.staging/`.

    python scripts/generate_demos.py --root data/aloha_sim_hard_train --tasks transfer_cube insertion \
        --mode hard --num-episodes 50 --height 224 --width 224
"""

from __future__ import annotations


def main(
    root: str,
    tasks: tuple[str, ...] = ("transfer_cube",),
    mode: str = "easy",
    pool: str = "train",
    num_episodes: int = 50,
    start_seed: int = 0,
    max_attempts: int | None = None,
    height: int = 224,
    width: int = 224,
    cameras: tuple[str, ...] = ("cam_high", "cam_left_wrist", "cam_right_wrist"),
    repo_id: str = "priorvla/aloha_sim",
) -> None:
    """Args:
    root: dataset folder to write (must not exist yet, unless it is a finished run's output).
    tasks: "transfer_cube" and/or "insertion"; each episode carries its task's prompt.
    mode: "easy" (stock scene) or "hard" (randomised, RoboTwin-2.0-style).
    pool: Hard's appearance pool: "train" for demos, "eval" for out-of-distribution evaluation.
    num_episodes: successful episodes to keep per task.
    start_seed: first seed of every task; seeds are consecutive (keep them below the evaluation seeds, 10000+).
    max_attempts: stop a task after this many seeds (default 2 x num_episodes).
    height, width: camera image size.
    cameras: which of cam_high, cam_left_wrist, cam_right_wrist to record.
    repo_id: LeRobot repo id in the dataset's metadata.
    """
    from priorvla_jax.sim import demos

    demos.generate(root, tasks=tasks, mode=mode, pool=pool, num_episodes=num_episodes, start_seed=start_seed,
                   max_attempts=max_attempts, height=height, width=width, cameras=cameras, repo_id=repo_id)


if __name__ == "__main__":
    import tyro

    tyro.cli(main)
