"""Exporting a training run as a shipped base: params/ (float32 Orbax, openpi's layout), assets/ (norm stats)
and made.json (the recipe), at most 25 MB so that it may live in the repository."""

from __future__ import annotations

import json
import pathlib
import shutil

MAX_EXPORT_BYTES = 25 * 2**20


def dir_bytes(path: pathlib.Path) -> int:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file())


def export(step_dir: pathlib.Path, out: pathlib.Path, made: dict, live: dict | None = None) -> pathlib.Path:
    """Copy a checkpoint's params/ (or write `live` params instead) and assets/ to `out` (replacing it) with
    made.json; at most 25 MB."""
    from priorvla_jax.models import params_io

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
