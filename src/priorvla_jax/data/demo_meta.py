"""What a simulated demo writer records inside the LeRobot dataset it writes: `meta/priorvla_demos.json`, the
settings its episodes were made with (tasks, modes, seeds, image size, ...; sim/demo_writer.py copies its
staging folder's settings.json there). A training run reads its dataset's tasks from it (training/made.py),
so a dataset copied without its staging folder still names them."""

from __future__ import annotations

import json
import pathlib
from typing import Any

PATH = pathlib.PurePosixPath("meta") / "priorvla_demos.json"


def read(root: str | pathlib.Path) -> dict[str, Any] | None:
    """The writer's settings of the dataset at root (None when it holds none). Datasets written before the
    record moved into them keep it only in the writer's `<root>.staging/settings.json`, which is read then."""
    root = pathlib.Path(root)
    for path in (root / PATH, root.parent / f"{root.name}.staging" / "settings.json"):
        if path.is_file():
            settings = json.loads(path.read_text())
            return settings if isinstance(settings, dict) else None
    return None


def tasks(root: str | pathlib.Path | None) -> list[str] | None:
    """The task names the dataset's episodes are of, as its writer recorded them (None: not recorded, e.g. a
    LeRobot dataset made elsewhere)."""
    settings = read(root) if root else None
    names = (settings or {}).get("tasks")
    return [str(t) for t in names] if isinstance(names, list) and all(isinstance(t, str) for t in names) else None
