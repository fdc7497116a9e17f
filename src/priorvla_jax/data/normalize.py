"""Norm stats in openpi's file format, normalisation (quantile or z-score) and its inverse, and a check.

File: `assets/<asset_id>/norm_stats.json` =
    {"norm_stats": {"state": {"mean": [...], "std": [...], "q01": [...], "q99": [...]}, "actions": {...}}}

Formulas (openpi's; docs/data.md, "Norm stats"):
    quantile: (x - q01) / (q99 - q01 + 1e-6) * 2 - 1        inverse: (y + 1) / 2 * (q99 - q01 + 1e-6) + q01
    z-score:  (x - mean) / (std + 1e-6)                      inverse: y * (std + 1e-6) + mean
A stats vector longer than the data's last axis is sliced with a warning (openpi once padded stats to 32);
a shorter one is an error. Unnormalising data *wider* than the stats (model output padded to 32) leaves the
extra dims unchanged, as openpi does.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import pathlib
from collections.abc import Mapping
from typing import Literal

import numpy as np

from priorvla_jax.data.errors import NormStatsError

logger = logging.getLogger(__name__)

NormMode = Literal["quantile", "zscore"]
NORM_MODES: tuple[str, ...] = ("quantile", "zscore")
_EPS = 1e-6
_FIELDS = ("mean", "std", "q01", "q99")
NORM_STATS_FILENAME = "norm_stats.json"


@dataclasses.dataclass(frozen=True)
class NormStats:
    """Statistics of one key ("state" or "actions"), each [D] float64. `source` names where they came from."""

    mean: np.ndarray
    std: np.ndarray
    q01: np.ndarray
    q99: np.ndarray
    source: str = "<in memory>"

    @property
    def dim(self) -> int:
        return int(self.mean.shape[-1])

    def sliced(self, dim: int) -> "NormStats":
        return dataclasses.replace(self, **{f: getattr(self, f)[:dim] for f in _FIELDS})


def _stats_for(stats: NormStats, key: str, data_dim: int) -> NormStats:
    """Stats cut to the data's dimension; error if the stats are shorter than the data."""
    if stats.dim < data_dim:
        raise NormStatsError(
            f"norm stats for {key!r} from {stats.source} have dimension {stats.dim}, but the data has "
            f"dimension {data_dim}: expected at least {data_dim} values per field (recompute the stats)"
        )
    if stats.dim > data_dim:
        _warn_once(
            f"norm stats for {key!r} from {stats.source} have dimension {stats.dim} > data dimension "
            f"{data_dim}; using the first {data_dim} (openpi padded some stats files to 32)"
        )
        return stats.sliced(data_dim)
    return stats


_warned: set[str] = set()


def _warn_once(message: str) -> None:
    if message not in _warned:
        _warned.add(message)
        logger.warning(message)


def normalize(x: np.ndarray, stats: NormStats, mode: NormMode, *, key: str) -> np.ndarray:
    """x: [..., D] -> normalised [..., D] float32 (stats sliced to D)."""
    s = _stats_for(stats, key, x.shape[-1])
    x64 = np.asarray(x, dtype=np.float64)
    if mode == "quantile":
        y = (x64 - s.q01) / (s.q99 - s.q01 + _EPS) * 2.0 - 1.0
    elif mode == "zscore":
        y = (x64 - s.mean) / (s.std + _EPS)
    else:
        raise ValueError(f"normalisation mode must be one of {NORM_MODES}, got {mode!r}")
    return y.astype(np.float32)


def unnormalize(y: np.ndarray, stats: NormStats, mode: NormMode, *, key: str) -> np.ndarray:
    """Inverse of `normalize` on the first min(D, stats.dim) dims; dims beyond the stats pass unchanged."""
    y64 = np.asarray(y, dtype=np.float64)
    dim = min(y64.shape[-1], stats.dim)
    s = stats.sliced(dim)
    head = y64[..., :dim]
    if mode == "quantile":
        head = (head + 1.0) / 2.0 * (s.q99 - s.q01 + _EPS) + s.q01
    elif mode == "zscore":
        head = head * (s.std + _EPS) + s.mean
    else:
        raise ValueError(f"normalisation mode must be one of {NORM_MODES}, got {mode!r}")
    return np.concatenate([head, y64[..., dim:]], axis=-1).astype(np.float32)


# ---------------------------------------------------------------------------------------------- file I/O


def norm_stats_path(assets_dir: str | pathlib.Path, asset_id: str) -> pathlib.Path:
    return pathlib.Path(assets_dir) / asset_id / NORM_STATS_FILENAME


def save_norm_stats(path: str | pathlib.Path, stats: Mapping[str, NormStats]) -> pathlib.Path:
    """Writes openpi's format (2-space indented JSON, float lists)."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "norm_stats": {
            key: {f: [float(v) for v in np.asarray(getattr(s, f), dtype=np.float64)] for f in _FIELDS}
            for key, s in stats.items()
        }
    }
    path.write_text(json.dumps(payload, indent=2))
    return path


def load_norm_stats(path: str | pathlib.Path) -> dict[str, NormStats]:
    """Reads a norm_stats.json written by openpi or by us. Raises NormStatsError naming the file."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise NormStatsError(
            f"norm stats file not found: {path} (run `python -m priorvla_jax.data.compute_norm_stats` for the "
            "config, or point the config at a base checkpoint's assets/<asset_id>/norm_stats.json)"
        )
    try:
        payload = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise NormStatsError(f"{path}: not valid JSON ({err})") from None
    if not isinstance(payload, dict) or not isinstance(payload.get("norm_stats"), dict):
        raise NormStatsError(f"{path}: expected a top-level object {{'norm_stats': {{key: stats}}}}")
    out: dict[str, NormStats] = {}
    for key, entry in payload["norm_stats"].items():
        if not isinstance(entry, dict):
            raise NormStatsError(f"{path}: norm_stats[{key!r}] must be an object with fields {list(_FIELDS)}")
        fields = {}
        for f in _FIELDS:
            if entry.get(f) is None:
                raise NormStatsError(
                    f"{path}: norm_stats[{key!r}] has no {f!r}; expected fields {list(_FIELDS)} "
                    "(quantile normalisation needs q01/q99)"
                )
            fields[f] = np.asarray(entry[f], dtype=np.float64)
            if fields[f].ndim != 1:
                raise NormStatsError(f"{path}: norm_stats[{key!r}][{f!r}] must be a flat list, got shape {fields[f].shape}")
        dims = {f: v.shape[0] for f, v in fields.items()}
        if len(set(dims.values())) != 1:
            raise NormStatsError(f"{path}: norm_stats[{key!r}] fields have different lengths {dims}")
        out[key] = NormStats(**fields, source=str(path))
    return out


# ---------------------------------------------------------------------------------------------- check


@dataclasses.dataclass(frozen=True)
class NormStatsReport:
    """Result of `check_norm_stats`: errors stop training; warnings are logged."""

    errors: tuple[str, ...]
    warnings: tuple[str, ...]

    def raise_if_errors(self) -> None:
        for w in self.warnings:
            logger.warning(w)
        if self.errors:
            raise NormStatsError("norm stats check failed:\n  " + "\n  ".join(self.errors))


def check_norm_stats(
    stats: Mapping[str, NormStats], expected_dims: Mapping[str, int], mode: NormMode
) -> NormStatsReport:
    """Checks stats against the config before training: missing keys, NaN/inf, zero range, dimensions.

    expected_dims: e.g. {"state": 8, "actions": 7}, the native dims the policy produces.
    Zero range (q99 == q01 for quantile, std == 0 for z-score) within the used dims is a warning: such a
    dimension is constant in the data and normalises to huge values if it ever varies.
    """
    errors: list[str] = []
    warnings: list[str] = []
    for key, dim in expected_dims.items():
        if key not in stats:
            errors.append(f"no stats for {key!r} (have {sorted(stats)}); expected {dim} dims")
            continue
        s = stats[key]
        if s.dim < dim:
            errors.append(f"{key!r} from {s.source}: stats have {s.dim} dims, data has {dim}")
            continue
        if s.dim > dim:
            warnings.append(f"{key!r} from {s.source}: stats have {s.dim} dims, data has {dim}; will use the first {dim}")
        used = s.sliced(dim)
        for f in _FIELDS:
            bad = np.flatnonzero(~np.isfinite(getattr(used, f)))
            if bad.size:
                errors.append(f"{key!r} from {s.source}: {f} is NaN/inf at dims {bad.tolist()}")
        width = used.q99 - used.q01 if mode == "quantile" else used.std
        zero = np.flatnonzero(np.isfinite(width) & (np.abs(width) <= 0.0))
        if zero.size:
            what = "q99 == q01" if mode == "quantile" else "std == 0"
            warnings.append(f"{key!r} from {s.source}: zero range ({what}) at dims {zero.tolist()}")
        if mode == "quantile" and np.any(width < 0):
            errors.append(f"{key!r} from {s.source}: q99 < q01 at dims {np.flatnonzero(width < 0).tolist()}")
    return NormStatsReport(tuple(errors), tuple(warnings))

