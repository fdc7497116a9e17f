"""Shared test set-up: where the shared reference data lives, and float32 matmuls everywhere."""

from __future__ import annotations

import os
import pathlib

import jax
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
