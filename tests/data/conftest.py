"""Locates ../shared (PRIORVLA_SHARED_DIR overrides); a missing folder fails, naming where it looked."""

import os
import pathlib

import pytest

REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]


def _shared_dir() -> pathlib.Path:
    return pathlib.Path(os.environ.get("PRIORVLA_SHARED_DIR", REPO_ROOT.parent / "shared"))


@pytest.fixture(scope="session")
def wire_dir() -> pathlib.Path:
    path = _shared_dir() / "fixtures" / "openpi_wire"
    if not (path / "decoded.npz").is_file():
        pytest.fail(
            f"openpi wire fixtures not found: looked for {path / 'decoded.npz'} "
            "(set PRIORVLA_SHARED_DIR to the folder holding fixtures/openpi_wire)"
        )
    return path


@pytest.fixture(scope="session")
def decoded(wire_dir):
    import numpy as np

    with np.load(wire_dir / "decoded.npz") as f:
        return {k: f[k] for k in f.files}


# ------------------------------------------------------------------------------ a LeRobot dataset on disk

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
