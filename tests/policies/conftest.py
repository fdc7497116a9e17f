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
