"""Shared test set-up: where the shared reference data lives, and float32 matmuls everywhere."""

from __future__ import annotations

import os
import pathlib

import jax
import numpy as np
import pytest

REPO_ROOT = pathlib.Path(__file__).resolve().parents[1]

# Exact float32 matmuls (matters on GPUs that default to TF32; a no-op on the CPU).
jax.config.update("jax_default_matmul_precision", "highest")


def _session_compilation_cache() -> None:
    """One XLA compilation cache for the test session, empty at its start: many tests build fresh jitted
    closures of the same tiny programs (train steps, samplers), and XLA compiles each only once (the same
    executables, so the same numbers; tests/training/test_training_loop.py: 317 s -> 135 s). Every run
    still compiles everything at least once; JAX_COMPILATION_CACHE_DIR, if set, is used instead."""
    import atexit
    import shutil
    import tempfile

    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return
    cache = tempfile.mkdtemp(prefix="priorvla_test_xla_cache_")
    atexit.register(shutil.rmtree, cache, ignore_errors=True)
    jax.config.update("jax_compilation_cache_dir", cache)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)


_session_compilation_cache()


def _existing_dir(env: str, default: pathlib.Path, what: str) -> pathlib.Path:
    path = pathlib.Path(os.environ.get(env, default)).expanduser()
    if not path.is_absolute():
        path = (REPO_ROOT / path).resolve()
    if not path.is_dir():
        pytest.fail(
            f"{what} not found at {path} (set {env}, default {default}); it ships in the shared folder "
            "next to the repository",
            pytrace=False,
        )
    return path


@pytest.fixture(scope="session")
def shared_dir() -> pathlib.Path:
    return _existing_dir("PRIORVLA_SHARED_DIR", REPO_ROOT.parent / "shared", "shared data folder")


@pytest.fixture(scope="session")
def pi05_fixture_dir() -> pathlib.Path:
    return _existing_dir(
        "PRIORVLA_FIXTURE_DIR", REPO_ROOT.parent / "shared" / "fixtures" / "openpi_pi05_tiny", "openpi pi0.5 fixture"
    )


def random_observation(config, batch: int, seed: int, masked_camera: str | None = None):
    """A random Observation for a Pi05Config: uniform images, prompts of random length with padding."""
    from priorvla_jax.models.observation import example_observation

    return example_observation(config, batch, np.random.default_rng(seed), masked_camera=masked_camera)


@pytest.fixture(scope="session")
def make_observation():
    return random_observation


@pytest.fixture(scope="session")
def wire_dir(shared_dir) -> pathlib.Path:
    """openpi-client's golden websocket frames (fixtures/openpi_wire)."""
    path = shared_dir / "fixtures" / "openpi_wire"
    if not (path / "decoded.npz").is_file():
        pytest.fail(f"openpi wire fixtures not found: looked for {path / 'decoded.npz'}", pytrace=False)
    return path


@pytest.fixture(scope="session")
def decoded(wire_dir):
    """Every leaf of the golden frames, flattened with '/'."""
    with np.load(wire_dir / "decoded.npz") as f:
        return {k: f[k] for k in f.files}


# --- a small LeRobot v3.0 dataset written with lerobot's own API (data and training tests) ---
EPISODES = ((12, "pick up the cube"), (3, "open drawer"), (20, "pick up the cube"), (7, "stack blocks"))
HORIZON = 5
FPS = 10
IMAGE_SHAPES = {"observation.images.top": (48, 64, 3), "observation.images.wrist": (32, 32, 3)}
LIBERO_REPACK = (
    (("observation/image",), "observation.images.top"),
    (("observation/wrist_image",), "observation.images.wrist"),
    (("observation/state",), "observation.state"),
    (("actions",), "action"),
    (("prompt",), "task"),
)


def action_value(ep: int, t: int, dim: int) -> float:
    """Known action pattern, so chunks and their padding can be checked exactly."""
    return ep * 100.0 + t + 0.1 * dim


@pytest.fixture(scope="session")
def tiny_dataset(lerobot_root):
    """The dataset's root and the facts tests check it against."""
    import types

    return types.SimpleNamespace(
        root=lerobot_root, repack=LIBERO_REPACK, horizon=HORIZON, episodes=EPISODES, fps=FPS,
        image_shapes=IMAGE_SHAPES, action_value=action_value,
    )


def write_lerobot_dataset(root: pathlib.Path, repo_id: str, fps: int, features: dict, episodes) -> pathlib.Path:
    """A LeRobot v3.0 dataset written with lerobot's own API; `episodes`: per episode, its frame dicts."""
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    ds = LeRobotDataset.create(repo_id, fps=fps, features=features, root=root, use_videos=False)
    for frames in episodes:
        for frame in frames:
            ds.add_frame(frame)
        ds.save_episode()
    ds.finalize()
    return root


@pytest.fixture(scope="session")
def lerobot_writer():
    """`write_lerobot_dataset`, for tests that need a dataset of another layout than `lerobot_root`'s."""
    return write_lerobot_dataset


@pytest.fixture(scope="session")
def lerobot_root(tmp_path_factory) -> pathlib.Path:
    """4 episodes (lengths 12, 3, 20, 7; the 3-frame one is shorter than H=5), two image cameras."""
    root = tmp_path_factory.mktemp("lerobot") / "tiny_libero"
    features = {
        **{k: {"dtype": "image", "shape": s, "names": ["height", "width", "channels"]} for k, s in IMAGE_SHAPES.items()},
        "observation.state": {"dtype": "float32", "shape": (8,), "names": None},
        "action": {"dtype": "float32", "shape": (7,), "names": None},
    }
    rng = np.random.default_rng(0)

    def frames(ep: int, length: int, task: str):
        for t in range(length):
            yield {
                **{k: rng.integers(0, 256, s, dtype=np.uint8) for k, s in IMAGE_SHAPES.items()},
                "observation.state": rng.normal(size=8).astype(np.float32),
                "action": np.array([action_value(ep, t, d) for d in range(7)], np.float32),
                "task": task,
            }

    episodes = (frames(ep, length, task) for ep, (length, task) in enumerate(EPISODES))
    return write_lerobot_dataset(root, "test/tiny_libero", FPS, features, episodes)
