"""The evaluation registry: every benchmark is declared once, in its own package's benchmark.py, with the control
rate, cameras and action size of its env module; LIBERO is registered but evaluated by its own protocol."""

from __future__ import annotations

import importlib

import pytest

from priorvla_jax.errors import SettingError
from priorvla_jax.sim import benchmarks
from priorvla_jax.sim.evaluate import EvalConfig


@pytest.mark.parametrize("name", benchmarks.NAMES)
def test_a_benchmark_is_its_packages_declaration(name):
    bench = benchmarks.get(name)
    assert bench is importlib.import_module(f"priorvla_jax.sim.{name}.benchmark").BENCHMARK and bench.name == name
    env_lib = importlib.import_module(f"priorvla_jax.sim.{name}.env")
    assert bench.fps == env_lib.CONTROL_HZ and bench.cameras == tuple(env_lib.CAMERAS)
    assert bench.video_camera in bench.cameras
    if name != "aloha":  # ALOHA's is its 14 joint targets, written out in its env
        assert bench.action_dim == env_lib.ACTION_DIM
    assert (bench.make_env is None) == (bench.client != "scripts/evaluate.py")


def test_libero_names_its_own_client():
    with pytest.raises(SettingError, match=r"libero is evaluated by its own protocol: python scripts/libero/evaluate\.py"):
        EvalConfig(benchmark="libero")
    with pytest.raises(SettingError, match="unknown benchmark 'robotwin'"):
        benchmarks.get("robotwin")
