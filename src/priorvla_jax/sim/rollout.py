"""Closed-loop episodes of any benchmark's env against a policy (a function request -> reply, in process or over
the websocket): query, check the reply, execute k actions of the chunk (or ACT's temporal ensemble of the
chunks covering each step), repeat until success or the step cap. `run_episode` runs one; `run_episodes`
runs many, N at once in lockstep with one batched policy call per round. Between queries nothing is
rendered (the env's step(action, observe=False)): the policy sees only the request after a chunk's last
action, and rendering is most of a step's cost."""

from __future__ import annotations

from collections.abc import Callable, Generator, Hashable, Sequence
import dataclasses
import hashlib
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


def _frame(env, obs: dict | None, camera: str, size: tuple[int, int] | None) -> np.ndarray:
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


def noise_seed(name: str, query: int) -> int:
    """The flow-matching noise seed of an episode's query (the request's `noise_seed`): a function of the
    episode and the query's index alone, so an episode's outcome does not depend on which episodes ran
    before it, beside it or in the same batch."""
    digest = hashlib.blake2b(f"{name}/query {query}".encode(), digest_size=8).digest()
    return int.from_bytes(digest, "little") >> 1  # < 2**63


def episode(env, task: str, mode: str, seed: int, k: int, video_camera: str | None = None,
            video_size: tuple[int, int] | None = None, temporal_ensemble: float | None = None, action_dim: int = 14,
            noise_seeds: bool = False) -> Generator[dict, Any, tuple[dict, list[np.ndarray]]]:
    """One closed-loop episode as a generator: yields each request, is sent the policy's reply to it (or the
    exception its query raised), and returns (record, frames) when the episode ends. run_episode drives one;
    run_episodes drives several in lockstep, one batched policy call per round.

    Between queries the env renders nothing (the request after the chunk's last action is the only one the
    policy sees; rendering is most of a step's cost), unless the video records the policy's images."""
    name = episode_name(task, mode, seed)
    obs = env.reset(seed)
    every_step = video_camera is not None and video_size is None
    frames = [] if video_camera is None else [_frame(env, obs, video_camera, video_size)]
    queries, t0 = 0, time.perf_counter()
    chunks: list[tuple[int, np.ndarray]] = []  # (query step, actions), the ones still covering a step to come
    while True:
        request = {**obs, "noise_seed": noise_seed(name, queries)} if noise_seeds else obs
        reply = yield request
        if isinstance(reply, BaseException):  # ServerError (text frame), closed connection, ...
            raise EvaluationError(f"episode {name}: query {queries + 1} failed: {reply}") from reply
        queries += 1
        actions, chunks = to_execute(check_actions(reply, k, name, action_dim), chunks, env.t, k, temporal_ensemble)
        for i, action in enumerate(actions):
            result = env.step(action, observe=every_step or i == len(actions) - 1)
            obs = result.observation
            if video_camera is not None:
                frames.append(_frame(env, obs, video_camera, video_size))
            if result.done:
                record = {"task": task, "mode": mode, "seed": seed, "success": bool(result.success),
                          "steps": env.t, "max_reward": int(env.max_reward), "queries": queries,
                          "wall_s": round(time.perf_counter() - t0, 3)}
                return record, frames


def run_episode(env, infer: Callable[[dict], dict], task: str, mode: str, seed: int, k: int,
                video_camera: str | None = None, video_size: tuple[int, int] | None = None,
                temporal_ensemble: float | None = None, action_dim: int = 14,
                noise_seeds: bool = False) -> tuple[dict, list[np.ndarray]]:
    """Runs one closed-loop episode: query, execute k actions (each chunk's own, or ensembled over the
    chunks covering each step), repeat until success or the step cap. Returns the episode record and (if
    video_camera) the frames [H, W, 3] of every step, at video_size (None: the policy's images).
    env: any benchmark's env (reset(seed) -> request, step(action, observe) -> StepResult, t, max_reward).
    noise_seeds: every request carries its noise_seed(episode, query)."""
    steps = episode(env, task, mode, seed, k, video_camera, video_size, temporal_ensemble, action_dim, noise_seeds)
    reply = None
    try:
        while True:
            request = steps.send(reply)
            try:
                reply = infer(request)
            except Exception as err:  # noqa: BLE001  (the episode names it)
                reply = err
    except StopIteration as done:
        return done.value


@dataclasses.dataclass(frozen=True)
class EpisodeSpec:
    """One episode of a run: its key in the log, the env it runs in, and how it runs (episode's arguments)."""

    key: tuple
    env_key: Hashable  # episodes with the same env_key may share an env (made by make_env(env_key))
    task: str
    mode: str
    seed: int
    extra: dict = dataclasses.field(default_factory=dict)  # added to the record (e.g. LIBERO's task_id)


def run_episodes(specs: Sequence[EpisodeSpec], make_env: Callable[[Hashable], Any],
                 infer_batch: Callable[[list[dict]], list[dict | BaseException]], num_envs: int,
                 on_done: Callable[[EpisodeSpec, dict, list[np.ndarray]], None], **episode_kwargs) -> None:
    """Runs the episodes, up to num_envs at once in lockstep: every round sends the current request of each
    running episode in one infer_batch call (replies in order; an exception in place of a reply fails its
    episode), then each steps its env through its chunk. An episode that ends hands its env slot to the next
    one in `specs` order; on_done(spec, record, frames) is called as each ends (not in `specs` order when
    num_envs > 1). A record's wall_s is the episode's share of the run's time (its own env work, an equal
    share of each batched call it was in). With noise_seeds (episode_kwargs) an episode's record does not depend on num_envs.
    Each slot keeps its env while the next episode has the same env_key; all are closed at the end."""
    if num_envs < 1:
        raise ValueError(f"num_envs must be positive, got {num_envs}")
    todo = list(specs)[::-1]
    slots: list[dict] = []  # per slot: env, env_key, spec, steps (the generator), request
    try:
        while todo or any(s["spec"] is not None for s in slots):
            for slot in [s for s in slots if s["spec"] is None] + [None] * (num_envs - len(slots)):
                if not todo:
                    break
                spec = todo.pop()
                if slot is None:
                    slot = {"env": None, "env_key": None}
                    slots.append(slot)
                if slot["env_key"] != spec.env_key:
                    if slot["env"] is not None:
                        slot["env"].close()
                    slot["env"], slot["env_key"] = make_env(spec.env_key), spec.env_key
                start = time.perf_counter()
                slot["spec"] = spec
                slot["steps"] = episode(slot["env"], spec.task, spec.mode, spec.seed, **episode_kwargs)
                slot["request"] = next(slot["steps"])
                slot["wall_s"] = time.perf_counter() - start
            running = [s for s in slots if s["spec"] is not None]
            start = time.perf_counter()
            replies = infer_batch([s["request"] for s in running])
            share = (time.perf_counter() - start) / len(running)  # the batched call's time, shared
            for slot, reply in zip(running, replies, strict=True):
                start = time.perf_counter()
                try:
                    slot["request"] = slot["steps"].send(reply)
                    slot["wall_s"] += share + time.perf_counter() - start
                except StopIteration as done:
                    spec, slot["spec"] = slot["spec"], None
                    record, frames = done.value
                    # Its share of the run's time: the records' wall_s add up to the run's, N at once or not.
                    record["wall_s"] = round(slot["wall_s"] + share + time.perf_counter() - start, 3)
                    on_done(spec, record, frames)
    finally:
        for slot in slots:
            if slot["env"] is not None:
                slot["env"].close()


def sequential(infer: Callable[[dict], dict]) -> Callable[[list[dict]], list[dict | BaseException]]:
    """An infer_batch of one-request queries, in order (a server connection, or a policy without batches)."""

    def infer_batch(requests: list[dict]) -> list[dict | BaseException]:
        out: list[dict | BaseException] = []
        for request in requests:
            try:
                out.append(infer(request))
            except Exception as err:  # noqa: BLE001  (the episode names it)
                out.append(err)
        return out

    return infer_batch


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
