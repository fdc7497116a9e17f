"""The memory estimate of scripts/perf/training.py compiles the train step ahead of time, on the CPU
without XLA's CPU-only YNNPACK fusions unless asked; both ways must compile (an option XLA does not know
would fail here, not in a 5-minute full-size run). The smallest model does: the options are what is tested."""

from __future__ import annotations

import math

from priorvla_jax.training import config as config_lib
from scripts.perf import training as perf_training


def test_compiled_memory_of_the_tiny_step_with_and_without_cpu_ynn_fusions():
    cfg = config_lib.get_config("pi05_full_tiny")
    for ynn in (False, True):
        m = perf_training.compiled_memory(cfg, 2, cpu_ynn_fusion=ynn)
        assert m["arguments_gib"] > 0 and m["temp_gib"] > 0
        assert math.isclose(m["peak_estimate_gib"], m["arguments_gib"] + m["outputs_gib"] - m["aliased_gib"] + m["temp_gib"])
