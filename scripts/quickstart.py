"""The README's main job: everything on the CPU from a fresh clone, no downloads.

1. writes a small synthetic bimanual-ALOHA LeRobot v3.0 dataset to data/tiny_aloha_sim (if missing): three
   56x56 cameras, 14-D state and actions following smooth per-episode trajectories, one task prompt;
2. computes its norm stats into assets/trossen/norm_stats.json (if missing);
3. trains the tiny PriorVLA config on it through the real data pipeline, with the progress bar, and ends
   with a checkpoint in checkpoints/priorvla_tiny/quickstart/ (resumed if it is already there).

    python scripts/quickstart.py [--steps 200]
"""

from __future__ import annotations

import dataclasses
import pathlib
import time

import numpy as np

CONFIG = "priorvla_tiny"
EXP_NAME = "quickstart"
CAMERAS = ("cam_high", "cam_left_wrist", "cam_right_wrist")


def write_tiny_aloha_dataset(root: pathlib.Path, *, episodes: int = 12, length: int = 40, size: int = 56, seed: int = 0) -> None:
    """A LeRobot v3.0 dataset written with lerobot's own API; images show a moving blob whose position
    tracks the arm state, so actions are predictable from the observation."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    features = {
        **{f"observation.images.{c}": {"dtype": "image", "shape": (size, size, 3), "names": ["height", "width", "channels"]} for c in CAMERAS},
        "observation.state": {"dtype": "float32", "shape": (14,), "names": None},
        "action": {"dtype": "float32", "shape": (14,), "names": None},
    }
    ds = LeRobotDataset.create("priorvla/tiny_aloha_sim", fps=50, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:size, 0:size] / size
    for _ in range(episodes):
        phase, amp = rng.uniform(0, 2 * np.pi, 14), rng.uniform(0.2, 0.8, 14)
        t = np.linspace(0, 1, length + 1)[:, None]
        traj = (amp * np.sin(2 * np.pi * t + phase)).astype(np.float32)  # [length + 1, 14]
        for i in range(length):
            cx, cy = 0.5 + 0.35 * traj[i, 0], 0.5 + 0.35 * traj[i, 7]
            blob = np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / 0.02)
            frame = {}
            for j, cam in enumerate(CAMERAS):
                img = np.stack([blob, np.roll(blob, 3 * j, axis=0), 0.5 * blob], -1)
                frame[f"observation.images.{cam}"] = (255 * img).astype(np.uint8)
            frame["observation.state"] = traj[i]
            frame["action"] = traj[i + 1]
            frame["task"] = "transfer the cube"
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()


def main(steps: int | None = None) -> None:
    """Args:
    steps: training steps (default: the config's).
    """
    from priorvla_jax.data.compute_norm_stats import compute_norm_stats
    from priorvla_jax.training import config as config_lib
    from priorvla_jax.training.checkpoints import experiment_dir, saved_steps
    from priorvla_jax.training.trainer import train

    config = dataclasses.replace(config_lib.get_config(CONFIG), exp_name=EXP_NAME)
    if steps is not None:
        config = dataclasses.replace(config, num_train_steps=steps)
    t0 = time.perf_counter()
    root = pathlib.Path(config.data.dataset.root)
    if not (root / "meta" / "info.json").is_file():
        print(f"[1/3] writing the synthetic dataset to {root}")
        write_tiny_aloha_dataset(root)
    else:
        print(f"[1/3] dataset found at {root}")
    stats = config.data.norm_stats_file()
    if not stats.is_file():
        print(f"[2/3] computing norm stats -> {stats}")
        compute_norm_stats(config.data)
    else:
        print(f"[2/3] norm stats found at {stats}")
    exp = experiment_dir(config.checkpoint_dir, config.name, EXP_NAME)
    print(f"[3/3] training {config.name} for {config.num_train_steps} steps -> {exp}")
    result = train(config, resume=bool(saved_steps(exp)))
    last = saved_steps(result["exp_dir"])[-1]
    print(f"done in {time.perf_counter() - t0:.0f} s: checkpoint {result['exp_dir'] / str(last)}")
    print(f"serve it:  python serve_policy.py --config {config.name} --checkpoint {result['exp_dir'] / str(last)}")


if __name__ == "__main__":
    import tyro

    tyro.cli(main)
