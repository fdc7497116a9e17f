"""Paths the project ships vs paths the user gives.

Config defaults that point into the repository's own shipped folders (the simulated-ALOHA base in
`pretrained/`, its norm stats) are resolved from the repository root, so that `python train.py
pi05_lora_sim` works from any directory. Everything else (datasets, checkpoint and assets outputs, and any
path given on the command line) stays relative to the current directory, as a user expects.
"""

from __future__ import annotations

import pathlib

# src/priorvla_jax/paths.py -> the repository (the package is installed editable from it).
REPO_ROOT = pathlib.Path(__file__).resolve().parents[2]
# Top-level folders of the repository whose content ships with the project.
SHIPPED_DIRS = ("pretrained",)


def shipped(path: str | None) -> str | None:
    """A relative path inside a shipped folder -> its absolute path in the repository; others unchanged."""
    if path is None:
        return None
    p = pathlib.PurePath(path)
    if p.is_absolute() or not p.parts or p.parts[0] not in SHIPPED_DIRS:
        return path
    return str(REPO_ROOT / p)
