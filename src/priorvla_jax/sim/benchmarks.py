"""The evaluation registry: every simulated benchmark by name, and what the core reads of one (its control rate,
reward scale, action size, cameras, evaluation defaults, env factory).

Each benchmark package declares its entry in one place, its own `benchmark.py` (`BENCHMARK`); this registry
is the core's only way into a benchmark package, and imports one only when it is asked for.

A benchmark's defaults are the last resort of an evaluation setting: the value the user passes comes first,
then the policy's own (the "evaluation" of its made.json, or the server's metadata), then these.
"""

from __future__ import annotations

from collections.abc import Callable
import dataclasses
from typing import Any

from priorvla_jax.errors import SettingError


@dataclasses.dataclass(frozen=True)
class Benchmark:
    """One benchmark.

    Attributes:
        name: what `--benchmark` names.
        action_dim: the env's action size.
        cameras: every camera name an env renders.
        video_camera: the camera the videos record by default.
        max_reward: the top of the env's reward ladder (ALOHA's 4; Meta-World's and LIBERO's success, 1).
        fps: the env's control rate, steps per second (the demos' fps; videos play at it: real time).
        policy_config: the config of the shipped base (an in-process checkpoint's default); None: none shipped.
        tasks: every task an evaluation by scripts/evaluate.py may name (Easy / Hard x seeds); () when the
            benchmark is evaluated by its own protocol (`client`).
        base_tasks: the shipped base's tasks (an evaluation's default).
        defaults: the evaluation settings when neither the user nor the policy gives them.
        make_env: (task, mode, pool, cameras, height, width, max_steps, prompt) -> env; None when the
            benchmark is evaluated by its own protocol.
        client: the script that evaluates it.
        group: task -> difficulty group (None: no groups).
    """

    name: str
    action_dim: int
    cameras: tuple[str, ...]
    video_camera: str
    max_reward: int
    fps: float
    policy_config: str | None
    tasks: tuple[str, ...] = ()
    base_tasks: tuple[str, ...] = ()
    defaults: dict[str, Any] = dataclasses.field(default_factory=dict)
    make_env: Callable[..., Any] | None = None
    client: str = "scripts/evaluate.py"
    group: Callable[[str], str] | None = None


def _aloha() -> Benchmark:
    from priorvla_jax.sim.aloha import benchmark

    return benchmark.BENCHMARK


def _metaworld() -> Benchmark:
    from priorvla_jax.sim.metaworld import benchmark

    return benchmark.BENCHMARK


def _libero() -> Benchmark:
    from priorvla_jax.sim.libero import benchmark

    return benchmark.BENCHMARK


_FACTORIES = {"aloha": _aloha, "metaworld": _metaworld, "libero": _libero}
NAMES = tuple(_FACTORIES)


def get(name: str) -> Benchmark:
    if name not in _FACTORIES:
        raise SettingError(f"unknown benchmark {name!r}; benchmarks: {list(_FACTORIES)}")
    return _FACTORIES[name]()
