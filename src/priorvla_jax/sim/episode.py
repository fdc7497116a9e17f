"""What every benchmark's simulator and scripted experts share: an env step's result, a recorded episode, and
the seed check (an episode is defined by an explicit integer seed, never by global or OS entropy)."""

from __future__ import annotations

import dataclasses

import numpy as np

from priorvla_jax.errors import SettingError


@dataclasses.dataclass(frozen=True)
class StepResult:
    """What an env's step(action, observe) returns. observation: the request after the step; None when the
    step was asked not to observe (nothing rendered: the episode loop renders only what the policy sees)."""

    observation: dict | None
    reward: int
    success: bool
    done: bool


def check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed < 2**32:
        raise SettingError(f"episodes are defined by an explicit integer seed in [0, 2**32), got {seed!r}")
    return int(seed)


@dataclasses.dataclass
class Episode:
    """One recorded episode. Per step t: the request seen before acting and the action taken."""

    seed: int
    states: np.ndarray  # [T, S] float32 (ALOHA: 14, Meta-World: 4, LIBERO: 8)
    actions: np.ndarray  # [T, A] float32 (ALOHA: 14, Meta-World: 4, LIBERO: 7)
    images: dict[str, np.ndarray]  # cam -> [T, 3, H, W] uint8
    prompt: str
    success: bool
    max_reward: int
