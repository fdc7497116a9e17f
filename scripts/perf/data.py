"""Loader throughput vs. the training step's consumption rate (results go in docs/data.md).

1. Writes a LeRobot v3.0 dataset with lerobot's own API (two 224x224 PNG cameras, 8-dim state, 7-dim
   actions), computes its norm stats.
2. Times the loader (samples/s) with 0 workers (in the calling thread), and N thread / process workers.
3. Times a jitted training step (loss + grad + AdamW) of the `pi05_tiny` model config on the loader's
   batches; if the model package cannot be imported, a stand-in jitted function (matmuls of similar
   FLOPs) is timed instead and the report says so.

    python scripts/perf/data.py --episodes 8 --frames 60 --batch 8 --steps 6 --workers 2
"""

from __future__ import annotations

import argparse
import pathlib
import tempfile
import time

import numpy as np


def write_dataset(root: pathlib.Path, episodes: int, frames: int) -> None:
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    image = {"dtype": "image", "shape": (224, 224, 3), "names": ["height", "width", "channels"]}
    features = {
        "observation.images.top": image,
        "observation.images.wrist": image,
        "observation.state": {"dtype": "float32", "shape": (8,), "names": None},
        "action": {"dtype": "float32", "shape": (7,), "names": None},
    }
    ds = LeRobotDataset.create("bench/libero_like", fps=10, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(0)
    # Smooth images (not noise) so PNG sizes and decode costs resemble camera frames.
    yy, xx = np.mgrid[0:224, 0:224]
    for ep in range(episodes):
        for t in range(frames):
            base = ((np.sin((xx + 3 * t + ep) / 17.0) + np.cos(yy / 23.0)) * 60 + 128).astype(np.uint8)
            ds.add_frame({
                "observation.images.top": np.stack([base, base[::-1], base.T], -1),
                "observation.images.wrist": np.stack([base.T, base, base[:, ::-1]], -1),
                "observation.state": rng.normal(size=8).astype(np.float32),
                "action": rng.normal(size=7).astype(np.float32),
                "task": ["pick up the cube", "open the drawer"][ep % 2],
            })
        ds.save_episode()
    ds.finalize()


def time_loader(loader, steps: int, batch: int) -> float:
    it = loader.iterate(start_step=0, num_steps=steps + 1)
    next(it)  # warm-up: pool start, first decode
    t0 = time.perf_counter()
    n = sum(1 for _ in it)
    return n * batch / (time.perf_counter() - t0)


def time_train_step(batch_dict, steps: int) -> tuple[float, str]:
    import jax
    import jax.numpy as jnp
    import optax

    batch = batch_dict["actions"].shape[0]
    try:
        from priorvla_jax.models.model_configs import get_model_config
        from priorvla_jax.models.observation import Observation
        from priorvla_jax.models.pi05 import Pi05

        model = Pi05(get_model_config("pi05_tiny"))
        params = model.init(jax.random.key(0))
        obs = Observation.from_batch(batch_dict)
        actions = jnp.asarray(batch_dict["actions"])

        def loss_fn(p, rng):
            return jnp.mean(model.compute_loss(p, rng, obs, actions))

        what = "pi05_tiny training step (loss + grad + AdamW)"
    except Exception as err:  # model not importable: a stand-in of similar cost
        what = f"stand-in jitted function (model unavailable: {type(err).__name__}: {err})"
        params = {"w": jnp.ones((1024, 1024)) * 1e-3}
        x = jnp.asarray(batch_dict["images"]["base_0_rgb"].reshape(batch, -1)[:, :1024])

        def loss_fn(p, rng):
            h = x
            for _ in range(16):
                h = jnp.tanh(h @ p["w"])
            return jnp.mean(h**2)

    opt = optax.adamw(1e-4)
    state = opt.init(params)

    @jax.jit
    def step(p, s, rng):
        loss, grads = jax.value_and_grad(loss_fn)(p, rng)
        updates, s = opt.update(grads, s, p)
        return optax.apply_updates(p, updates), s, loss

    params, state, loss = step(params, state, jax.random.key(1))  # compile
    jax.block_until_ready(loss)
    t0 = time.perf_counter()
    for i in range(steps):
        params, state, loss = step(params, state, jax.random.key(i))
    jax.block_until_ready(loss)
    return steps * batch / (time.perf_counter() - t0), what


def main() -> None:
    parser = argparse.ArgumentParser(prog="perf/data.py", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--frames", type=int, default=60)
    parser.add_argument("--batch", type=int, default=8)
    parser.add_argument("--steps", type=int, default=6)
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()

    from priorvla_jax.data.compute_norm_stats import compute_stats
    from priorvla_jax.data.data_config import DataConfig, LoaderConfig
    from priorvla_jax.data.lerobot_source import DatasetSpec
    from priorvla_jax.data.loader import DataLoader
    from priorvla_jax.data.tokenizer import TINY_TOKENIZER_PATH

    with tempfile.TemporaryDirectory() as tmp:
        root = pathlib.Path(tmp) / "ds"
        t0 = time.perf_counter()
        write_dataset(root, args.episodes, args.frames)
        print(f"dataset: {args.episodes} episodes x {args.frames} frames written in {time.perf_counter() - t0:.1f}s")
        cfg = DataConfig(
            dataset=DatasetSpec(root=str(root)), policy="libero",
            repack=((("observation/image",), "observation.images.top"), (("observation/wrist_image",), "observation.images.wrist"),
                    (("observation/state",), "observation.state"), (("actions",), "action"), (("prompt",), "task")),
            action_horizon=10, tokenizer_path=str(TINY_TOKENIZER_PATH), max_token_len=32,
            discrete_state_input=False, image_size=(56, 56),
        )
        t0 = time.perf_counter()
        stats = compute_stats(cfg, progress=False)
        print(f"norm stats over {args.episodes * args.frames} frames: {time.perf_counter() - t0:.2f}s")
        results = {}
        for label, workers, kind in (("0 workers (main thread)", 0, "thread"), ("1 thread worker", 1, "thread"),
                                     (f"{args.workers} thread workers", args.workers, "thread"),
                                     (f"{args.workers} process workers", args.workers, "process")):
            lc = LoaderConfig(global_batch_size=args.batch, num_workers=workers, worker_type=kind, prefetch=max(2, workers))
            with DataLoader(cfg, lc, norm_stats=stats) as loader:
                results[label] = time_loader(loader, args.steps, args.batch)
            print(f"loader, {label}: {results[label]:.1f} samples/s")
        with DataLoader(cfg, LoaderConfig(global_batch_size=args.batch), norm_stats=stats) as loader:
            first = loader.batch_at(0)
        rate, what = time_train_step(first, args.steps)
        print(f"consumption, {what}, batch {args.batch}: {rate:.1f} samples/s")


if __name__ == "__main__":
    main()
