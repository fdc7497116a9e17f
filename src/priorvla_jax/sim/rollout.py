"""Closed-loop episodes of any benchmark's env against a policy (a function request -> reply, in process or over
the websocket): query, check the reply, execute k actions of the chunk (or ACT's temporal ensemble of the
chunks covering each step), repeat until success or the step cap. `run_episode` runs one; `run_episodes`
runs many, N at once with each env in a worker process. Between queries nothing is rendered (the env's
step(action, observe=False)): the policy sees only the request after a chunk's last action, and rendering
is most of a step's cost."""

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
            noise_seeds: bool = False, observe_every_step: bool = False,
            ) -> Generator[dict, Any, tuple[dict, list[np.ndarray]]]:
    """One closed-loop episode as a generator: yields each request, is sent the policy's reply to it (or the
    exception its query raised), and returns (record, frames) when the episode ends. run_episode drives one;
    run_episodes drives several, each in its own slot.

    Between queries the env renders nothing (the request after the chunk's last action is the only one the
    policy sees; rendering is most of a step's cost), unless the video records the policy's images or
    observe_every_step asks for every step's request (the loop before: a reference to compare with)."""
    name = episode_name(task, mode, seed)
    obs = env.reset(seed)
    every_step = observe_every_step or (video_camera is not None and video_size is None)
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
    try:
        request = next(steps)
        while True:
            request = steps.send(_ask(infer, request))
    except StopIteration as done:
        return done.value


def _ask(infer: Callable[[dict], dict], request: dict) -> dict | BaseException:
    """The policy's reply, or the exception its query raised (the episode names it)."""
    try:
        return infer(request)
    except Exception as err:  # noqa: BLE001  (ServerError, a closed connection, a refused request, ...)
        return err


@dataclasses.dataclass(frozen=True)
class EpisodeSpec:
    """One episode of a run: its key in the log, the env it runs in, and how it runs (episode's arguments)."""

    key: tuple
    env_key: Hashable  # episodes with the same env_key may share an env (made by make_env(env_key))
    task: str
    mode: str
    seed: int
    extra: dict = dataclasses.field(default_factory=dict)  # added to the record (e.g. LIBERO's task_id)


class _Slot:
    """Where one episode at a time runs, in this process: start(spec) and send(reply) work, then result() is
    ("request", request) or ("done", record, frames)."""

    def __init__(self, make_env: Callable[[Hashable], Any], episode_kwargs: dict):
        self.make_env, self.episode_kwargs = make_env, episode_kwargs
        self.env, self.env_key, self.steps, self.outcome = None, None, None, None

    def start(self, spec: EpisodeSpec) -> None:
        if self.env_key != spec.env_key:
            if self.env is not None:
                self.env.close()
            self.env, self.env_key = self.make_env(spec.env_key), spec.env_key
        self.steps = episode(self.env, spec.task, spec.mode, spec.seed, **self.episode_kwargs)
        self.outcome = ("request", next(self.steps))

    def send(self, reply: dict | BaseException) -> None:
        try:
            self.outcome = ("request", self.steps.send(reply))
        except StopIteration as done:
            self.outcome = ("done", *done.value)

    def result(self) -> tuple:
        return self.outcome

    def close(self) -> None:
        if self.env is not None:
            self.env.close()
            self.env = None


def _serve_slot(conn, make_env: Callable[[Hashable], Any], episode_kwargs: dict) -> None:
    """A worker process's loop: one _Slot driven over the pipe (commands start / send / close)."""
    slot = _Slot(make_env, episode_kwargs)
    try:
        while True:
            command, arg = conn.recv()
            if command == "close":
                return
            try:
                getattr(slot, command)(arg)
                conn.send(slot.result())
            except Exception as err:  # noqa: BLE001  (raised again in the main process)
                conn.send(("error", type(err).__name__, str(err), isinstance(err, EvaluationError)))
    finally:
        slot.close()


class _WorkerSlot:
    """A _Slot in a worker process of its own: start and send return at once, result() waits for it."""

    def __init__(self, context, make_env: Callable[[Hashable], Any], episode_kwargs: dict):
        self.conn, child = context.Pipe()
        self.process = context.Process(target=_serve_slot, args=(child, make_env, episode_kwargs), daemon=True,
                                       name="priorvla-env")
        self.process.start()
        child.close()

    def start(self, spec: EpisodeSpec) -> None:
        self.conn.send(("start", spec))

    def send(self, reply: dict | BaseException) -> None:
        if isinstance(reply, BaseException):  # its text is what the episode reports; the type may not pickle
            reply = RuntimeError(str(reply))
        self.conn.send(("send", reply))

    def result(self) -> tuple:
        try:
            outcome = self.conn.recv()
        except EOFError as err:
            raise EvaluationError(f"an env worker process ended (exit code {self.process.exitcode})") from err
        if outcome[0] == "error":
            _, kind, message, evaluation = outcome
            raise EvaluationError(message if evaluation else f"env worker: {kind}: {message}")
        return outcome

    def close(self) -> None:
        if self.process.is_alive():
            try:
                self.conn.send(("close", None))
            except OSError:
                pass
            self.process.join(timeout=30)
        if self.process.is_alive():
            self.process.terminate()
        self.conn.close()


def _ready(slots: list, running: dict[int, EpisodeSpec]) -> list[int]:
    """The running slots whose result is in (waiting for at least one): an in-process slot always is."""
    local = [i for i in running if isinstance(slots[i], _Slot)]
    if local:
        return local
    from multiprocessing.connection import wait

    ready = set(wait([slots[i].conn for i in running]))
    return [i for i in running if slots[i].conn in ready]


def run_episodes(specs: Sequence[EpisodeSpec], make_env: Callable[[Hashable], Any], infer: Callable[[dict], dict],
                 num_envs: int, on_done: Callable[[EpisodeSpec, dict, list[np.ndarray]], None],
                 **episode_kwargs) -> None:
    """Runs the episodes, up to num_envs at once, with on_done(spec, record, frames) as each ends (not in
    `specs` order when num_envs > 1).

    num_envs 1: one at a time in this process. More: each env lives in a worker process of its own (spawned;
    make_env must pickle) and the policy is asked in this process, one request at a time, whenever a
    worker has one: the workers step, render and reset while the policy answers the others, never waiting
    for each other, and every query is the very call one at a time makes (with noise_seeds, the same
    records). An episode that ends hands its slot to the next of `specs`; a slot keeps its env while the
    next episode has the same env_key. A record's wall_s is the episode's share of the run's time (the
    time between events shared equally by the episodes running), so the records' add up to the run's.
    """
    if num_envs < 1:
        raise ValueError(f"num_envs must be positive, got {num_envs}")
    todo = list(specs)[::-1]
    slots: list = []
    try:
        if num_envs == 1:
            slots.append(_Slot(make_env, episode_kwargs))
        else:
            import multiprocessing

            context = multiprocessing.get_context("spawn")
            slots += [_WorkerSlot(context, make_env, episode_kwargs) for _ in range(min(num_envs, len(todo)))]
        running: dict[int, EpisodeSpec] = {}  # slot index -> its episode
        wall: dict[int, float] = {}  # slot index -> its episode's share of the time so far (its reset included)
        last = time.perf_counter()
        for i, slot in enumerate(slots):
            if todo:
                running[i], wall[i] = todo.pop(), 0.0
                slot.start(running[i])
        while running:
            for i in _ready(slots, running):
                outcome = slots[i].result()
                now = time.perf_counter()
                for j in running:
                    wall[j] += (now - last) / len(running)
                last = now
                if outcome[0] == "request":
                    slots[i].send(_ask(infer, outcome[1]))
                    continue
                spec, (_, record, frames) = running.pop(i), outcome
                record["wall_s"] = round(wall.pop(i), 3)
                on_done(spec, record, frames)
                if todo:  # the next episode starts (resets) while the others are answered
                    running[i], wall[i] = todo.pop(), 0.0
                    slots[i].start(running[i])
    finally:
        for slot in slots:
            slot.close()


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
