"""One closed-loop episode of any benchmark's env against a policy (a function request -> reply, in process or
over the websocket): query, check the reply, execute k actions of the chunk (or ACT's temporal ensemble of
the chunks covering each step), repeat until success or the step cap."""

from __future__ import annotations

from collections.abc import Callable
import time
from typing import Any

import numpy as np


class EvaluationError(RuntimeError):
    """An episode could not be evaluated (server error frame, bad reply, lost connection)."""


def episode_name(task: str, mode: str, seed: int) -> str:
    return f"{task}/{mode}/seed {seed}"


def check_actions(reply: Any, k: int, name: str, action_dim: int = 14) -> np.ndarray:
    """The actions [H, action_dim] of a reply (H >= k), or an EvaluationError naming the episode."""
    if not isinstance(reply, dict) or "actions" not in reply:
        keys = sorted(reply) if isinstance(reply, dict) else type(reply).__name__
        raise EvaluationError(f"episode {name}: reply has no 'actions' (got {keys})")
    actions = np.asarray(reply["actions"])
    if actions.ndim != 2 or actions.shape[1] != action_dim:
        raise EvaluationError(f"episode {name}: expected actions [H, {action_dim}], got shape {actions.shape}")
    if actions.shape[0] < k:
        raise EvaluationError(f"episode {name}: the server returned {actions.shape[0]} actions per chunk, "
                              f"fewer than execute_steps={k}")
    actions = actions.astype(np.float64)
    if not np.all(np.isfinite(actions)):
        raise EvaluationError(f"episode {name}: the server returned non-finite actions")
    return actions


def _frame(env, obs: dict, camera: str, size: tuple[int, int] | None) -> np.ndarray:
    if size is None:
        return np.ascontiguousarray(obs["images"][camera].transpose(1, 2, 0))
    return env.render_view(camera, *size)


def ensembled(chunks: list[tuple[int, np.ndarray]], t: int, k: int, m: float) -> np.ndarray:
    """Actions [k, 14] for steps t..t+k-1: per step, the mean of every chunk's prediction for it over the
    chunks (query step, actions [H, 14]; oldest first) that cover it, the i-th oldest weighted exp(-m i)."""
    out = []
    for step in range(t, t + k):
        preds = np.stack([a[step - t0] for t0, a in chunks if 0 <= step - t0 < len(a)])
        w = np.exp(-m * np.arange(len(preds)))
        out.append(np.einsum("c,ca->a", w, preds) / w.sum())
    return np.stack(out)


def to_execute(actions: np.ndarray, chunks: list[tuple[int, np.ndarray]], t: int, k: int,
               temporal_ensemble: float | None) -> tuple[np.ndarray, list[tuple[int, np.ndarray]]]:
    """The k actions [k, 14] to execute from step t after a query returned `actions` [H, 14], and the chunks
    still covering a step to come (query step, actions; oldest first) with this one appended: the chunk's
    own first k, or with temporal_ensemble m, ensembled(...) over the chunks that cover each step."""
    if temporal_ensemble is None:
        return actions[:k], chunks
    chunks = [(q, a) for q, a in chunks if t - q < len(a)] + [(t, actions)]
    return ensembled(chunks, t, k, temporal_ensemble), chunks


def run_episode(env, infer: Callable[[dict], dict], task: str, mode: str, seed: int, k: int,
                video_camera: str | None = None, video_size: tuple[int, int] | None = None,
                temporal_ensemble: float | None = None, action_dim: int = 14) -> tuple[dict, list[np.ndarray]]:
    """Runs one closed-loop episode: query, execute k actions (each chunk's own, or ensembled over the
    chunks covering each step), repeat until success or the step cap. Returns the episode record and (if
    video_camera) the frames [H, W, 3] of every step, at video_size (None: the policy's images).
    env: any benchmark's env (reset(seed) -> request, step(action) -> StepResult, t, max_reward)."""
    name = episode_name(task, mode, seed)
    obs = env.reset(seed)
    frames = [] if video_camera is None else [_frame(env, obs, video_camera, video_size)]
    queries, t0 = 0, time.perf_counter()
    chunks: list[tuple[int, np.ndarray]] = []  # (query step, actions), the ones still covering a step to come
    while True:
        try:
            reply = infer(obs)
        except Exception as err:  # ServerError (text frame), closed connection, ...
            raise EvaluationError(f"episode {name}: query {queries + 1} failed: {err}") from err
        queries += 1
        actions, chunks = to_execute(check_actions(reply, k, name, action_dim), chunks, env.t, k, temporal_ensemble)
        for action in actions:
            result = env.step(action)
            obs = result.observation
            if video_camera is not None:
                frames.append(_frame(env, obs, video_camera, video_size))
            if result.done:
                record = {"task": task, "mode": mode, "seed": seed, "success": bool(result.success),
                          "steps": env.t, "max_reward": int(env.max_reward), "queries": queries,
                          "wall_s": round(time.perf_counter() - t0, 3)}
                return record, frames


class EpisodeProgress:
    """A progress bar of finished episodes and their successes so far, as training's shows its steps (nothing
    is shown when not enabled)."""

    def __init__(self, total: int, desc: str, enabled: bool):
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc=desc, unit="ep", disable=not enabled)
        self.successes = 0

    @property
    def finished(self) -> int:
        return self.bar.n

    def done(self, record: dict, **postfix) -> None:
        self.successes += bool(record["success"])
        self.bar.update(1)
        self.bar.set_postfix(successes=f"{self.successes}/{self.bar.n}", **postfix)

    def close(self) -> None:
        self.bar.close()
