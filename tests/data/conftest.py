"""A small LeRobot v3.0 dataset written with lerobot's own API (the shared-data fixtures are in
tests/conftest.py)."""

import pathlib

import pytest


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


@pytest.fixture(scope="session")
def lerobot_root(tmp_path_factory) -> pathlib.Path:
    """4 episodes (lengths 12, 3, 20, 7; the 3-frame one is shorter than H=5), two image cameras."""
    import numpy as np
    from lerobot.datasets.lerobot_dataset import LeRobotDataset

    root = tmp_path_factory.mktemp("lerobot") / "tiny_libero"
    features = {
        **{k: {"dtype": "image", "shape": s, "names": ["height", "width", "channels"]} for k, s in IMAGE_SHAPES.items()},
        "observation.state": {"dtype": "float32", "shape": (8,), "names": None},
        "action": {"dtype": "float32", "shape": (7,), "names": None},
    }
    ds = LeRobotDataset.create("test/tiny_libero", fps=FPS, features=features, root=root, use_videos=False)
    rng = np.random.default_rng(0)
    for ep, (length, task) in enumerate(EPISODES):
        for t in range(length):
            ds.add_frame({
                **{k: rng.integers(0, 256, s, dtype=np.uint8) for k, s in IMAGE_SHAPES.items()},
                "observation.state": rng.normal(size=8).astype(np.float32),
                "action": np.array([action_value(ep, t, d) for d in range(7)], np.float32),
                "task": task,
            })
        ds.save_episode()
    ds.finalize()
    return root
