"""Expert takeover: the policy drives an episode to step t0, then the scripted expert is re-planned from the
simulator's state there and finishes it (DAgger-style data aggregation for chunked policies).

A base trained on the expert's demos only ever saw the expert's states (with noise-injected detours); its
own misses (a grasp 2 cm high, a reach 2 cm short) compound from states the demos never show and it never
retries. Per-frame DAgger labels (the expert's action at every state the policy visits) do not fit a
policy trained on action chunks of recorded trajectories: a 50-step chunk label would mix the expert's
answers at states the policy, not the expert, went to. So the data is takeover demos: only the expert's
part from t0 on is recorded, an ordinary trajectory that starts at a state of the policy's.

Re-planning is state-based, per arm, on the task's own waypoints (experts.nominal_waypoints from the
grippers' current poses and the objects' current positions):
  - the arm heads for its next waypoint in time, at most SPEED per step; a gripper change (close, open)
    that the arm reaches late first finishes the motion it owes with the gripper as it was, then changes
    the gripper over the nominal duration (a close that started 2 cm above the cube goes down open first);
  - a picking arm whose object is not in its fingers although its close is past (an empty grasp, a cube
    pushed away) goes back above the object and picks again; one whose pick approach is off the object
    by more than OFF_TARGET in the horizontal plane goes above it first instead of descending obliquely;
  - both arms' remaining waypoints are delayed by the larger of the two arms' delays (the arm needing
    less waits where it is first), so the task's hand-offs keep their order;
  - TransferCube: the receiving (left) gripper's meeting pose follows the cube where the right gripper
    actually holds it (CubeHandover), so an off-centre grasp is still taken over; Insertion keeps the
    expert's peg alignment (experts.PegAlignment), started at its delayed time.
The re-planned end-effector pass runs in the mocap variant of the same scene from a copy of the joint
env's physical state; its joints become the joint commands, as in experts.plan.
"""

from __future__ import annotations

from collections.abc import Callable
import dataclasses

import mujoco
import numpy as np

from priorvla_jax.sim.aloha import env as env_lib
from priorvla_jax.sim.aloha import experts

TASKS = ("transfer_cube", "insertion")
# Which arm (0 left, 1 right) takes which object (index into the task's object poses). TransferCube's left
# arm "picks" the cube from the right gripper at the meeting point.
PICKS = {"transfer_cube": {0: 0, 1: 0}, "insertion": {0: 1, 1: 0}}
# Indices, in each arm's waypoint list of both tasks, of its pick: at the approach pose (open), at the
# grasp pose (open), closed.
APPROACH, GRASP, CLOSED = 1, 2, 3
# Where an object held by an arm sits relative to that arm's finger point (env.finger_points), world frame
# (m); measured on the expert's episodes (TransferCube: the cube in the right gripper -35, 0, -74 mm over
# 140-280 steps, in the left 53-55, 0-3, -4-+4 mm after the handover; Insertion: the peg in the right
# -33..-37, 0, -70 mm, the socket in the left 33-35, 0, -60 mm).
HOLD_OFFSET = {("transfer_cube", 1): (-0.035, 0.0, -0.074), ("transfer_cube", 0): (0.054, 0.0, 0.0),
               ("insertion", 1): (-0.035, 0.0, -0.071), ("insertion", 0): (0.034, 0.0, -0.060)}
HOLD_TOLERANCE = 0.025  # m, from HOLD_OFFSET
# A commanded-closed gripper whose measured opening (normalised) stays above this holds something: closed
# on nothing it reaches 0.10; on the cube 0.60, the socket 0.65, the peg 0.35.
BLOCKED_OPENING = 0.25
SPEED = 0.003  # m per step at most for the motion a re-planned arm owes (the expert reaches at ~2.5 mm/step)
ARRIVED = 0.01  # m: closer than this to a gripper-change waypoint, the gripper changes where it is
OFF_TARGET = 0.015  # m, horizontal: a pick approach farther off its object goes above the object first
MIN_STEPS = 5  # steps at least to the first re-planned waypoint
CLOSE_HERE_STEPS = 10  # an arm found holding its object before its close is due closes over this many steps
# TransferCube: where the cube sits relative to the meeting point when the left gripper closes on it in
# the expert's episodes (1, 1, -17 mm, +-3 mm over Easy and Hard seeds).
CUBE_AT_MEET = np.array([0.001, 0.001, -0.017])
MEET = np.array([0.0, 0.5, 0.25])  # experts.transfer_cube_waypoints' meeting point, before table_dz


class CubeHandover:
    """TransferCube: offsets the left gripper's target by where the cube is against where the expert has
    it, low-pass filtered, from `start` (the right gripper at the meeting point) until `stop` (the left
    starts closing); then held."""

    GAIN = 0.15  # fraction of the remaining difference taken per step
    LIMIT = 0.04  # m: the offset never exceeds this (a cube that far off is not in the right gripper)

    def __init__(self, start: int, stop: int, table_dz: float):
        self.start, self.stop = start, stop
        self.expected = MEET + [0.0, 0.0, table_dz] + CUBE_AT_MEET
        self.correction = np.zeros(3)

    def update(self, t: int, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        if self.start <= t < self.stop:
            self.correction += self.GAIN * (data.qpos[16:19] - self.expected - self.correction)
            norm = np.linalg.norm(self.correction)
            if norm > self.LIMIT:
                self.correction *= self.LIMIT / norm
        return self.correction, np.zeros(3)


def holds(task: str, arm: int, command: float, opening: float, finger: np.ndarray, obj: np.ndarray) -> bool:
    """Whether `arm` holds its object: commanded closed (< 0.5), the measured opening blocked above
    BLOCKED_OPENING, and the object within HOLD_TOLERANCE of where a held one sits (HOLD_OFFSET)."""
    near = np.linalg.norm(obj - finger - np.asarray(HOLD_OFFSET[(task, arm)])) < HOLD_TOLERANCE
    return bool(command < 0.5 and opening > BLOCKED_OPENING and near)


def _delayed(w: experts.Waypoint, d: int) -> experts.Waypoint:
    return dataclasses.replace(w, t=w.t + d)


def resume_arm(waypoints: list, t0: int, xyz: np.ndarray, quat: np.ndarray, gripper: float, target: int,
               close_here: bool = False) -> tuple[list, int]:
    """An arm's waypoints from its pose at t0 to waypoints[target] (the later ones are not included), and
    the delay with which it reaches the target. The target is reached no earlier than its own time and no
    faster than SPEED. A gripper change in place (a close or an open) that the arm is still ARRIVED away
    from starts with the owed motion, the gripper as it was before the change. close_here: first close the
    gripper where the arm is (over CLOSE_HERE_STEPS), then go on."""
    w, prev = waypoints[target], waypoints[target - 1]
    out = [experts._wp(t0, xyz, quat, gripper)]
    if close_here:
        out.append(experts._wp(t0 + CLOSE_HERE_STEPS, xyz, quat, 0.0))
    t = out[-1].t
    dist = float(np.linalg.norm(xyz - w.xyz))
    need = max(MIN_STEPS, int(np.ceil(dist / SPEED)))
    if prev.gripper != w.gripper and np.allclose(prev.xyz, w.xyz) and dist > ARRIVED:
        out += [experts._wp(t + need, w.xyz, w.quat, prev.gripper),
                experts._wp(t + need + (w.t - prev.t), w.xyz, w.quat, w.gripper)]
    else:
        out.append(experts._wp(max(w.t, t + need), w.xyz, w.quat, w.gripper))
    return out, out[-1].t - w.t


def choose_target(task: str, arm: int, waypoints: list, t0: int, xyz: np.ndarray, held_here: bool,
                  held_anywhere: bool) -> tuple[int, bool]:
    """(the waypoint index an arm heads for next, whether it first closes where it is): the next in time,
    unless its pick must be redone (its close is past and no gripper holds the object: go back to the
    approach pose), is done early (it holds the object already: close here, go on after the close) or
    approaches off its line (go back to the approach pose rather than descend obliquely)."""
    target = next((i for i, w in enumerate(waypoints) if w.t > t0), len(waypoints) - 1)
    if target > CLOSED and not held_anywhere:
        return APPROACH, False
    if target <= CLOSED and held_here:
        return CLOSED + 1, True
    if target in (GRASP, CLOSED) and off_line(xyz, waypoints[APPROACH].xyz, waypoints[GRASP].xyz) > OFF_TARGET:
        return APPROACH, False
    return target, False


def off_line(xyz: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    """Distance (m) of xyz from the line through a and b."""
    u = (b - a) / np.linalg.norm(b - a)
    d = xyz - a
    return float(np.linalg.norm(d - (d @ u) * u))


def takeover_plan(task: str, t0: int, start: list, grippers: tuple[float, float], openings: tuple[float, float],
                  fingers: np.ndarray, objects: np.ndarray, placed: np.ndarray, table_dz: float, horizon: int
                  ) -> tuple[list, list, object]:
    """(left, right) waypoints from t0 on and the feedback for the end-effector pass.

    start: the grippers' current mocap poses [(xyz, wxyz)] x 2; grippers: their last commands (0 closed,
    1 open); openings: their measured openings; fingers [2, 3]: env.finger_points; objects [n, 7]: current
    poses; placed [n, 7]: the poses the episode placed them at (their height on the table)."""
    if task not in TASKS:
        raise ValueError(f"expert takeover supports {TASKS}, not {task!r}")
    # Grasp targets from where the objects are now, at the height the expert's plan assumes for them.
    target_poses = objects.copy()
    target_poses[:, 2] = placed[:, 2]
    nominal = experts.nominal_waypoints(task, target_poses, table_dz, horizon, start)
    # held[arm]: whether the arm holds the object it takes.
    held = {arm: holds(task, arm, grippers[arm], openings[arm], fingers[arm], objects[o, :3])
            for arm, o in PICKS[task].items()}
    plans, delays = [], []
    for arm in (0, 1):
        o = PICKS[task][arm]
        target, close_here = choose_target(task, arm, nominal[arm], t0, start[arm][0], held[arm],
                                           any(held[a] for a, other in PICKS[task].items() if other == o))
        head, delay = resume_arm(nominal[arm], t0, *start[arm], grippers[arm], target, close_here)
        plans.append((head, target))
        delays.append(delay)
    delay = max(delays)
    out = []
    for arm, ((head, target), own) in enumerate(zip(plans, delays)):
        wait = delay - own  # this arm waits where it is, so both arms' later waypoints shift alike
        head = [head[0]] + ([_delayed(head[0], wait)] if wait else []) + [_delayed(w, wait) for w in head[1:]]
        out.append(head + [_delayed(w, delay) for w in nominal[arm][target + 1:]])
    left, right = out
    if task == "transfer_cube":
        # The right gripper at the meeting point (its waypoint 5) until the left starts closing (its 2).
        feedback = CubeHandover(max(t0, nominal[1][5].t + delay), nominal[0][2].t + delay, table_dz)
    else:
        feedback = experts.PegAlignment(experts.PegAlignment.start_step(horizon) + delay)
    return left, right, feedback


def finish(env: env_lib.AlohaSimEnv, grippers: tuple[float, float]) -> np.ndarray:
    """Joint actions [max_steps - env.t, 14] of the expert re-planned from the env's current state.
    grippers: the grippers' last commands (the measured openings lag them)."""
    task, t0, horizon = env.config.task, env.t, env.config.max_steps
    model = experts.ee_model(task, env.scene)
    data = mujoco.MjData(model)
    # The end-effector variant has the joint variant's bodies and joints; its 4 actuators are the fingers.
    data.qpos[:], data.qvel[:] = env.data.qpos, env.data.qvel
    data.ctrl[:] = env.data.ctrl[[6, 7, 14, 15]]
    mujoco.mj_forward(model, data)
    start = experts.start_mocap(model, data)
    state = env.state()
    placed = env_lib.place_objects(env_lib.sample_object_poses(task, env.seed), env.scene.table_dz)
    left, right, feedback = takeover_plan(task, t0, start, grippers, (float(state[6]), float(state[13])),
                                          env.finger_points(), env.object_poses(), placed, env.scene.table_dz,
                                          horizon)
    return experts.track(model, data, left, right, range(t0, horizon), feedback)


@dataclasses.dataclass
class Snapshot:
    """An env's physical state and episode counters at one step, to run several takeovers from."""

    data: mujoco.MjData
    t: int
    max_reward: int
    grippers: tuple[float, float]
    observation: dict


def snapshot(env: env_lib.AlohaSimEnv, grippers: tuple[float, float], observation: dict) -> Snapshot:
    data = mujoco.MjData(env.model)
    mujoco.mj_copyData(data, env.model, env.data)
    return Snapshot(data, env.t, env.max_reward, grippers, observation)


def restore(env: env_lib.AlohaSimEnv, snap: Snapshot) -> dict:
    """Puts the env back to the snapshot (of its current episode); returns the observation there."""
    mujoco.mj_copyData(env.data, env.model, snap.data)
    env.t, env.max_reward = snap.t, snap.max_reward
    return snap.observation


def drive(env: env_lib.AlohaSimEnv, infer: Callable[[dict], dict], seed: int, switches: list[int], k: int,
          temporal_ensemble: float | None) -> dict[int, Snapshot]:
    """Runs the policy from reset(seed) exactly as rollout.run_episode does (queries at steps 0, k, 2k, ...,
    k actions of each chunk executed, own or ensembled) and snapshots the env at each of `switches` it
    reaches before the episode ends, mid-chunk or not. A switch at 0 is the reset state.

    A switch never causes a query: the snapshots are states of the rollout evaluation itself produces
    (a re-query at a switch step would shift every later query off evaluation's grid)."""
    from priorvla_jax.sim.rollout import check_actions, to_execute

    obs = env.reset(seed)
    grippers = (0.0, 0.0)  # experts start closed: the start pose's fingers
    snaps: dict[int, Snapshot] = {}
    todo = sorted(switches)

    def take_due() -> None:
        while todo and todo[0] <= env.t:
            step = todo.pop(0)
            if step == env.t:  # a step already passed (a negative one) is never reached
                snaps[step] = snapshot(env, grippers, obs)

    chunks: list[tuple[int, np.ndarray]] = []
    take_due()
    while todo:
        reply = check_actions(infer(obs), k, f"{env.config.task} seed {seed}")
        actions, chunks = to_execute(reply, chunks, env.t, k, temporal_ensemble)
        for action in actions:
            result = env.step(action)
            obs, grippers = result.observation, (float(action[6]), float(action[13]))
            if result.done:
                return snaps
            take_due()
            if not todo:  # every switch taken: the rest of the rollout is not needed
                return snaps
    return snaps


def run_takeover(env: env_lib.AlohaSimEnv, snap: Snapshot) -> experts.Episode:
    """From a snapshot, the re-planned expert finishes the episode; records its part (every request seen
    and action taken from the snapshot's step on) to the step cap, as the demos are.

    Its success is the top reward at the last step: the task still done at the end (the cube held, lifted;
    the peg in), since the recorded part runs past the first top reward, and a takeover that completes the
    handover then drops the cube would teach the drop."""
    obs = restore(env, snap)
    actions = finish(env, snap.grippers)
    states, images, taken = [], {c: [] for c in env.config.cameras}, []
    success = False
    for a in actions:
        states.append(obs["state"])
        for c, img in obs["images"].items():
            images[c].append(img)
        taken.append(a)
        res = env.step(a)
        obs, success = res.observation, res.success
        if env.t >= env.config.max_steps:  # as the demos, recorded to the step cap (the arms' retreat too)
            break
    return experts.Episode(seed=int(env.seed), states=np.stack(states), actions=np.stack(taken),
                           images={c: np.stack(v) for c, v in images.items()}, prompt=env.config.task_prompt,
                           success=success, max_reward=env.max_reward)
