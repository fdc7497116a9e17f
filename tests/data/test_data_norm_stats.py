"""Norm stats: streamed stats vs exact numpy, openpi file format, 32-padded files, checks, the command."""

import dataclasses
import json
import logging

import numpy as np
import pytest

from priorvla_jax.data.compute_norm_stats import compute_norm_stats, compute_stats
from priorvla_jax.data.data_config import DataConfig
from priorvla_jax.data.errors import NormStatsError
from priorvla_jax.data.lerobot_source import DatasetSpec, LeRobotSource
from priorvla_jax.data.normalize import (
    NormStats,
    check_norm_stats,
    load_norm_stats,
    normalize,
    save_norm_stats,
    unnormalize,
)
from priorvla_jax.data.policy_base import make_bool_mask
from priorvla_jax.data.running_stats import RunningStats


def _assert_matches_numpy(stats: NormStats, x: np.ndarray):
    x = x.reshape(-1, x.shape[-1]).astype(np.float64)
    np.testing.assert_allclose(stats.mean, x.mean(0), rtol=1e-5, atol=1e-12)
    np.testing.assert_allclose(stats.std, x.std(0), rtol=1e-5, atol=1e-12)
    tol = (x.max(0) - x.min(0)) / 5000
    for q, got in ((0.01, stats.q01), (0.99, stats.q99)):
        err = np.abs(got - np.quantile(x, q, axis=0))
        assert np.all(err <= tol + 1e-12), (q, err, tol)


def test_running_stats_match_numpy_on_awkward_data():
    rng = np.random.default_rng(0)
    x = np.concatenate([
        rng.normal(1e4, 1.0, (30_000, 1)),          # large offset: naive E[x^2] - E[x]^2 would lose the std
        rng.exponential(3.0, (30_000, 1)),          # skewed
        rng.integers(0, 3, (30_000, 1)).astype(float),  # few distinct values (ties at the quantiles)
        np.zeros((30_000, 1)),                      # constant
    ], axis=1)
    s = RunningStats()
    # Two passes over the same chunks of uneven size.
    chunks = np.array_split(x, [7, 1000, 1001, 17_000])
    for c in chunks:
        s.update_moments(c)
    for c in chunks:
        s.update_histogram(c)
    _assert_matches_numpy(s.finish(), x)


def _source(ds):
    return LeRobotSource(DatasetSpec(root=str(ds.root)), action_horizon=ds.horizon, action_key="action")


def _config(ds, tmp_path, **kw):
    return DataConfig(dataset=DatasetSpec(root=str(ds.root)), policy="libero", repack=ds.repack,
                      action_horizon=ds.horizon, assets_dir=str(tmp_path / "assets"), **kw)


def test_dataset_stats_match_exact_numpy_over_transformed_samples(tiny_dataset, tmp_path, monkeypatch):
    # A delta mask on the first 3 dims so the stats must be taken after delta actions.
    import policies.libero as libero
    from priorvla_jax.data import policy_base

    monkeypatch.setitem(
        policy_base._POLICY_FACTORIES,
        "libero",
        lambda **kw: dataclasses.replace(libero.make_policy(**kw), delta_mask=make_bool_mask(3, -4)),
    )
    cfg = _config(tiny_dataset, tmp_path)
    source = _source(tiny_dataset)
    stats = compute_stats(cfg, progress=False, source=source)
    # Independent path: LeRobot's own per-frame __getitem__ (delta timestamps, padding), then numpy.
    states, actions = [], []
    for i in range(len(source)):
        item = source.sample(i)
        state, chunk = item["observation.state"], item["action"].astype(np.float64)
        chunk[:, :3] -= state[:3]
        states.append(state)
        actions.append(chunk)
    _assert_matches_numpy(stats["state"], np.stack(states))
    _assert_matches_numpy(stats["actions"], np.stack(actions))
    assert np.stack(actions).reshape(-1, 7).shape[0] == 42 * tiny_dataset.horizon  # every step of every chunk


def test_compute_norm_stats_command_writes_openpi_file(tiny_dataset, tmp_path):
    cfg = _config(tiny_dataset, tmp_path, asset_id="tiny")
    path = compute_norm_stats(cfg, progress=False)
    assert path == tmp_path / "assets" / "tiny" / "norm_stats.json"
    payload = json.loads(path.read_text())
    assert list(payload) == ["norm_stats"] and sorted(payload["norm_stats"]) == ["actions", "state"]
    for key, dim in (("state", 8), ("actions", 7)):
        assert list(payload["norm_stats"][key]) == ["mean", "std", "q01", "q99"]
        assert all(len(v) == dim for v in payload["norm_stats"][key].values())
    loaded = cfg.load_norm_stats()
    assert loaded["actions"].dim == 7
    # A config can instead reuse a base checkpoint's shipped stats.
    ckpt = tmp_path / "ckpt"
    (ckpt / "assets" / "tiny").mkdir(parents=True)
    (ckpt / "assets" / "tiny" / "norm_stats.json").write_text(path.read_text())
    from_ckpt = dataclasses.replace(cfg, assets_dir=str(tmp_path / "elsewhere"), base_checkpoint_dir=str(ckpt))
    assert from_ckpt.norm_stats_file() == ckpt / "assets" / "tiny" / "norm_stats.json"
    np.testing.assert_array_equal(from_ckpt.load_norm_stats()["state"].q99, loaded["state"].q99)


def test_file_round_trip_and_openpi_written_file(tmp_path):
    rng = np.random.default_rng(1)
    stats = {k: NormStats(*(rng.normal(size=5) for _ in range(4))) for k in ("state", "actions")}
    back = load_norm_stats(save_norm_stats(tmp_path / "a" / "norm_stats.json", stats))
    for k in stats:
        for f in ("mean", "std", "q01", "q99"):
            np.testing.assert_array_equal(getattr(back[k], f), getattr(stats[k], f))
    # What openpi's pydantic model_dump_json(indent=2) writes (ints allowed, extra keys ignored).
    openpi_text = (
        '{\n  "norm_stats": {\n    "state": {\n      "mean": [\n        0.5,\n        -1\n      ],\n'
        '      "std": [\n        1e-05,\n        2.0\n      ],\n      "q01": [\n        -1.0,\n        -3.0\n      ],\n'
        '      "q99": [\n        1.0,\n        3.0\n      ]\n    }\n  }\n}'
    )
    (tmp_path / "openpi.json").write_text(openpi_text)
    s = load_norm_stats(tmp_path / "openpi.json")["state"]
    np.testing.assert_array_equal(s.mean, [0.5, -1.0])
    np.testing.assert_array_equal(s.std, [1e-5, 2.0])


def test_32_padded_openpi_file_is_sliced(tmp_path, caplog):
    rng = np.random.default_rng(2)
    native = NormStats(rng.normal(size=8), rng.uniform(1, 2, 8), rng.uniform(-2, -1, 8), rng.uniform(1, 2, 8))
    pad = lambda v: np.concatenate([v, np.zeros(24)])  # noqa: E731  openpi padded with zeros
    path = save_norm_stats(tmp_path / "norm_stats.json", {"state": NormStats(*(pad(getattr(native, f)) for f in ("mean", "std", "q01", "q99")))})
    padded = load_norm_stats(path)["state"]
    assert padded.dim == 32
    x = rng.normal(size=(3, 8))
    with caplog.at_level(logging.WARNING):
        got = normalize(x, padded, "quantile", key="state")
    np.testing.assert_allclose(got, (x - native.q01) / (native.q99 - native.q01 + 1e-6) * 2 - 1, rtol=1e-6)
    assert any("dimension 32 > data dimension 8" in r.message for r in caplog.records)
    np.testing.assert_allclose(unnormalize(got, padded, "quantile", key="state"), x, atol=1e-5)
    report = check_norm_stats({"state": padded}, {"state": 8}, "quantile")
    assert not report.errors and any("32 dims" in w for w in report.warnings)


def test_check_reports_nan_zero_range_and_dim_mismatch(tmp_path):
    s = NormStats(np.array([0.0, np.nan, 1.0]), np.ones(3), np.array([0.0, 0.0, 1.0]), np.array([1.0, 1.0, 1.0]), source="f.json")
    report = check_norm_stats({"state": s, "actions": s}, {"state": 3, "actions": 4}, "quantile")
    assert any("mean is NaN/inf at dims [1]" in e for e in report.errors)
    assert any("'actions' from f.json: stats have 3 dims, data has 4" in e for e in report.errors)
    assert any("zero range (q99 == q01) at dims [2]" in w for w in report.warnings)
    with pytest.raises(NormStatsError, match="norm stats check failed"):
        report.raise_if_errors()
    assert check_norm_stats({"state": s}, {"state": 1}, "quantile").errors == ()


def test_missing_or_malformed_stats_file_names_it(tmp_path):
    with pytest.raises(NormStatsError, match=str(tmp_path / "x.json")):
        load_norm_stats(tmp_path / "x.json")
    (tmp_path / "bad.json").write_text(json.dumps({"norm_stats": {"state": {"mean": [1.0], "std": [1.0]}}}))
    with pytest.raises(NormStatsError, match=r"bad.json: norm_stats\['state'\] has no 'q01'"):
        load_norm_stats(tmp_path / "bad.json")
    (tmp_path / "ragged.json").write_text(json.dumps({"norm_stats": {"state": {"mean": [1.0], "std": [1.0], "q01": [0.0, 1.0], "q99": [1.0]}}}))
    with pytest.raises(NormStatsError, match="different lengths"):
        load_norm_stats(tmp_path / "ragged.json")
