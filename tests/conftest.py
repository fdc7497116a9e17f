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
    from priorvla_jax.models.observation import Observation

    rng = np.random.default_rng(seed)
    h, w = config.image_resolution
    lengths = rng.integers(3, config.max_token_len, size=batch)
    mask = np.arange(config.max_token_len)[None] < lengths[:, None]
    return Observation(
        images={k: rng.uniform(-1, 1, (batch, h, w, 3)).astype(np.float32) for k in config.camera_keys},
        image_masks={k: np.full((batch,), k != masked_camera) for k in config.camera_keys},
        tokenized_prompt=np.where(mask, rng.integers(1, config.vocab_size, mask.shape), 0).astype(np.int32),
        tokenized_prompt_mask=mask,
    )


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
