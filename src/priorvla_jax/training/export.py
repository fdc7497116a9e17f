"""Exporting a training run as a shipped base: params/ (float32 Orbax, openpi's layout), assets/ (norm stats)
and made.json (the recipe), at most 25 MB so that it may live in the repository."""

from __future__ import annotations

import json
import pathlib
import shutil

from priorvla_jax.errors import UserError

MAX_EXPORT_BYTES = 25 * 2**20


class ExportFolderError(UserError, FileExistsError):
    """The export's folder holds something that is not an earlier export (it is never deleted)."""


def check_replaceable(out: pathlib.Path) -> None:
    """An export replaces only an absent folder, an empty one or an earlier export (made.json beside params/)."""
    out = pathlib.Path(out)
    if not out.exists() or (out.is_dir() and not any(out.iterdir())):
        return
    if not (out / "made.json").is_file() or not (out / "params").is_dir():
        raise ExportFolderError(f"{out} exists and is not an earlier export (no made.json and params/); an export "
                                f"replaces only its own: pass another output folder, or move {out} away")


def dir_bytes(path: pathlib.Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def export(step_dir: pathlib.Path, out: pathlib.Path, made: dict, live: dict | None = None) -> pathlib.Path:
    """Copy a checkpoint's params/ (or write `live` params instead) and assets/ to `out` (replacing an earlier
    export there; any other existing `out` is refused, ExportFolderError) with made.json; at most 25 MB."""
    from priorvla_jax.models import params_io

    check_replaceable(out)
    tmp = out.parent / f".{out.name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    if live is None:
        shutil.copytree(step_dir / "params", tmp / "params")
    else:
        params_io.save_params(tmp / "params", live)
    shutil.copytree(step_dir / "assets", tmp / "assets")
    (tmp / "made.json").write_text(json.dumps(made, indent=2) + "\n")
    size = dir_bytes(tmp)
    if size > MAX_EXPORT_BYTES:
        raise ValueError(f"export of {step_dir} is {size / 2**20:.1f} MB, over the {MAX_EXPORT_BYTES / 2**20:.0f} MB "
                         f"that may ship in the repository")
    check_replaceable(out)
    shutil.rmtree(out, ignore_errors=True)
    tmp.rename(out)
    return out


def hardware() -> str:
    """What trained it: the JAX device kind and, on the CPU, the core count."""
    import os

    import jax

    dev = jax.devices()[0]
    return f"{dev.device_kind} ({jax.default_backend()}, {os.cpu_count()} host cores)"


def run_metrics(exp: pathlib.Path, last: int) -> list[dict]:
    """The run's logged metrics up to step `last`."""
    lines = (exp / "metrics.jsonl").read_text().splitlines()
    return [m for m in (json.loads(line) for line in lines if line.strip()) if m["step"] <= last]
