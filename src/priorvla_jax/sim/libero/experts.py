"""Scripted waypoint experts for LIBERO's pick-and-place tasks (LIBERO-Object, LIBERO-Spatial), driven from
the simulator's object poses.

A task's goal is read from its BDDL problem (`("in", object, "<target>_contain_region")`, `("on", object,
target)` or `("on", object, <a region site of an object>)`, e.g. the stove's cook region); the expert moves the grip site (the point between the finger pads) through waypoints on the
OSC_POSE controller: above the grasp point -> down -> close -> lift -> above the place point -> lower ->
open -> up. The place point is where the grip site must be for the object to sit over the target, from the
object's offset to the grip site measured once it is held. Geometry comes from the collision geoms'
bounding boxes in the world frame at the start of the episode (after LIBERO's settle steps):
  * boxes, bottles and cans are grasped across their narrower horizontal side near their top; the Panda's
    fingers close along world y at LIBERO's start orientation, so an object wider in y than in x (and too
    wide for the fingers) is grasped with the hand turned 90 degrees about the vertical;
  * bowls, wider than the gripper opens, are grasped by pinching the rim wall (fingers across it) on the
    side (-y, -x or +y) where the hand's footprint clears the other objects' geoms.
Actions are LIBERO's [7]: position deltas (1 = 5 cm a step), axis-angle rotation deltas (1 = 0.5 rad) that
servo the hand back to its start orientation (turned by the grasp's yaw), and the gripper (-1 open, +1
closed). `run_expert` records the requests and actions of one episode.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from priorvla_jax.sim.libero import env as env_lib

OPEN, CLOSED = -1.0, 1.0
POS_SCALE = 0.05  # m per unit of position action (OSC_POSE's output_max)
ROT_SCALE = 0.5  # rad per unit of rotation action
FINGER_SPAN = 0.065  # widest object (m) the fingers grasp comfortably (they open to ~8 cm)
INTEGRAL_GAIN = 0.1  # of the position error, accumulated per step within a phase
HOVER = 0.10  # m above the object's top for the approach and the carry
GRIP_SITE = "gripper0_grip_site"
HAND_HALF_LENGTH = 0.105  # m, the Panda hand along the fingers' closing axis
HAND_HALF_WIDTH = 0.03  # m, across it


@dataclasses.dataclass(frozen=True)
class Box:
    """Axis-aligned bounds [3] in the world frame (m)."""

    lo: np.ndarray
    hi: np.ndarray

    @property
    def center(self) -> np.ndarray:
        return (self.lo + self.hi) / 2

    @property
    def size(self) -> np.ndarray:
        return self.hi - self.lo


@dataclasses.dataclass(frozen=True)
class Goal:
    """What a pick-and-place task asks: `relation` ("in" / "on") `obj` the `target` (object names), or with
    `region` set, on that region (a site of `target`, e.g. the stove's cook region, the cabinet's top)."""

    relation: str
    obj: str
    target: str
    region: str | None = None


class ExpertError(RuntimeError):
    """The task is not one the waypoint experts know (not a single pick-and-place goal)."""


def goal_of(raw_env) -> Goal:
    """The task's goal from its BDDL problem: one ("in" | "on", object, target) predicate, the target an
    object, an object's containing region, or (for "on") a region site of an object."""
    goals = raw_env.env.parsed_problem["goal_state"]
    if len(goals) != 1 or len(goals[0]) != 3 or goals[0][0] not in ("in", "on"):
        raise ExpertError(f"the waypoint experts solve one ('in' | 'on', object, target) goal, got {goals}")
    relation, obj, target = goals[0]
    bodies, sites = raw_env.env.obj_body_id, raw_env.env.object_sites_dict
    region = None
    if target.endswith("_contain_region"):
        target = target.removesuffix("_contain_region")
    elif relation == "on" and target in sites and getattr(sites[target], "parent_name", None) in bodies:
        region, target = target, sites[target].parent_name
    missing = [n for n in (obj, target) if n not in bodies]
    if missing:
        raise ExpertError(f"goal {goals[0]}: no object body named {missing} (objects: {sorted(bodies)}; "
                          "regions only as an 'on' target)")
    return Goal(relation, obj, target, region)


def region_box(model, data, site: str, parent: list[Box]) -> Box:
    """Bounds of a region site (a box site, its half-sizes turned into the world), its top raised to the
    highest of the parent object's geoms over it (a stove's burner plate stands above its cook region)."""
    site_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, site)
    if site_id < 0:
        raise ExpertError(f"no site named {site!r} in the scene")
    half = np.abs(data.site_xmat[site_id].reshape(3, 3)) @ model.site_size[site_id]
    lo, hi = data.site_xpos[site_id] - half, data.site_xpos[site_id] + half
    over = [b.hi[2] for b in parent if np.all(b.lo[:2] < hi[:2]) and np.all(b.hi[:2] > lo[:2])]
    return Box(lo, np.array([hi[0], hi[1], max([hi[2], *over])]))


def geom_boxes(model, data, body_id: int) -> list[Box]:
    """World bounds of each collision geom of a body and its descendants (the corners of its local box)."""
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], float)
    boxes = []
    for g in range(model.ngeom):
        b = model.geom_bodyid[g]
        while b != body_id and b != 0:
            b = model.body_parentid[b]
        if b != body_id or (model.geom_contype[g] == 0 and model.geom_conaffinity[g] == 0):
            continue
        center, half = model.geom_aabb[g][:3], model.geom_aabb[g][3:]
        corners = data.geom_xpos[g] + (center + signs * half) @ data.geom_xmat[g].reshape(3, 3).T
        boxes.append(Box(corners.min(0), corners.max(0)))
    return boxes


def body_box(model, data, body_id: int) -> Box:
    """World bounds of the collision geoms of a body and its descendants."""
    boxes = geom_boxes(model, data, body_id)
    if not boxes:
        raise ExpertError(f"body {model.body(body_id).name} has no collision geoms")
    return Box(np.min([b.lo for b in boxes], 0), np.max([b.hi for b in boxes], 0))


def is_bowl(name: str) -> bool:
    return "bowl" in name


def hand_footprint(point: np.ndarray, yaw: float) -> Box:
    """Where the hand is over the table when its grip site is at `point` with `yaw`: the Panda hand is
    ~21 cm long along the fingers' closing axis (world y at yaw 0) and ~6 cm across, and reaches from the
    pads up."""
    half = np.array([HAND_HALF_WIDTH, HAND_HALF_LENGTH]) if yaw == 0 else np.array([HAND_HALF_LENGTH, HAND_HALF_WIDTH])
    lo = np.array([*(point[:2] - half), point[2] - 0.01])
    return Box(lo, np.array([*(point[:2] + half), np.inf]))


def overlap(a: Box, b: Box) -> float:
    """Volume-free measure of how much two boxes overlap: the smallest overlap along the axes (<= 0: apart)."""
    return float(np.min(np.minimum(a.hi, b.hi) - np.maximum(a.lo, b.lo)))


def grasp_plan(box: Box, name: str, obstacles: list[Box] = ()) -> tuple[np.ndarray, float]:
    """(grip-site point [3], yaw in rad) to grasp an object with bounds `box`, keeping the hand off the
    `obstacles` (the other objects' bounds) where it can."""
    if is_bowl(name):
        # Pinch the rim wall (fingers across it, the grip point about the wall's middle) on the side where
        # the hand hits nothing: the -y side (fingers along y), else the robot's (-x) or the +y side.
        wall, z = 0.007, box.hi[2] - 0.02
        candidates = [(np.array([box.center[0], box.lo[1] + wall, z]), 0.0),
                      (np.array([box.lo[0] + wall, box.center[1], z]), np.pi / 2),
                      (np.array([box.center[0], box.hi[1] - wall, z]), 0.0)]
        clash = [max([overlap(hand_footprint(p, yaw), o) for o in obstacles] + [0.0]) for p, yaw in candidates]
        return candidates[int(np.argmin(clash))]
    turn = box.size[1] > FINGER_SPAN and box.size[0] < box.size[1]
    # The pads close 3 cm below the top, or on a flat box as low as they can without touching the floor
    # (their lower edge is ~5 mm under the grip site).
    z = max(box.hi[2] - 0.03, box.lo[2] + 0.012)
    return np.array([box.center[0], box.center[1], z]), (np.pi / 2 if turn else 0.0)


def yaw_rotation(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotation_error(goal: np.ndarray, current: np.ndarray) -> np.ndarray:
    """World-frame axis-angle [3] that turns `current` into `goal` (3x3 rotations): OSC_POSE's delta."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, (goal @ current.T).ravel())  # [w, x, y, z]
    if quat[0] < 0:
        quat = -quat
    angle = 2 * np.arccos(np.clip(quat[0], -1.0, 1.0))
    sin_half = np.linalg.norm(quat[1:])
    return np.zeros(3) if sin_half < 1e-9 else quat[1:] / sin_half * angle


class WaypointExpert:
    """Closed-loop waypoint controller for one episode: call `act()` after each env step."""

    def __init__(self, env: env_lib.LiberoEnv):
        self.env = env
        raw = env.raw.env
        self.model, self.data = raw.sim.model._model, raw.sim.data._data
        self.site = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, GRIP_SITE)
        if self.site < 0:
            raise ExpertError(f"no site {GRIP_SITE!r} in the scene")
        self.goal = goal_of(env.raw)
        self.obj_id, self.target_id = raw.obj_body_id[self.goal.obj], raw.obj_body_id[self.goal.target]
        obj, target = self._box(self.obj_id), self._box(self.target_id)
        if self.goal.region is not None:
            target = region_box(self.model, self.data, self.goal.region,
                                geom_boxes(self.model, self.data, self.target_id))
        grasp, yaw = grasp_plan(obj, self.goal.obj, self._obstacles(raw.obj_body_id))
        self.start_rot = self.data.site_xmat[self.site].reshape(3, 3).copy()
        self.goal_rot = yaw_rotation(yaw) @ self.start_rot
        carry_z = max(obj.hi[2], target.hi[2]) + HOVER
        # (name, grip-site target or None = hold, gripper, steps at most, position tolerance in m)
        self.phases = [
            ("above", np.array([grasp[0], grasp[1], carry_z]), OPEN, 80, 0.01),
            ("down", grasp, OPEN, 60, 0.006),
            ("close", None, CLOSED, 12, None),
            ("lift", np.array([grasp[0], grasp[1], carry_z]), CLOSED, 60, 0.02),
            ("carry", None, CLOSED, 100, None),  # carry / lower / up: set once lifted (_place_targets)
            ("lower", None, CLOSED, 60, None),
            ("open", None, OPEN, 10, None),
            ("up", None, OPEN, 20, None),
        ]
        self.target_box = target  # where the object goes (the target object's or region's bounds)
        self.phase, self.phase_steps, self.hold, self.integral = 0, 0, None, np.zeros(3)

    def _box(self, body_id: int) -> Box:
        return body_box(self.model, self.data, body_id)

    def _obstacles(self, bodies: dict[str, int]) -> list[Box]:
        """Bounds of every collision geom of the other objects (one box each: a cabinet's union would also
        cover its open drawer's inside)."""
        return [box for name, b in bodies.items() if name != self.goal.obj
                for box in geom_boxes(self.model, self.data, b)]

    def _place_targets(self) -> None:
        """Carry / lower / up waypoints from where the object hangs relative to the grip site now."""
        site = self.data.site_xpos[self.site]
        obj = self._box(self.obj_id)
        offset = obj.center - site  # object centre relative to the grip site while held
        target = self.target_box
        bottom_to_center = obj.center[2] - obj.lo[2]
        if self.goal.relation == "in":  # drop it from just above the container's rim, centred over it
            place = np.array([target.center[0], target.center[1], target.hi[2] + bottom_to_center + 0.01])
        else:  # set it down on the target's top
            place = np.array([target.center[0], target.center[1], target.hi[2] + bottom_to_center + 0.005])
        grip_place = place - offset
        carry = np.array([grip_place[0], grip_place[1], max(site[2], grip_place[2] + 0.05)])
        self.phases[4] = ("carry", carry, CLOSED, 100, 0.015)
        self.phases[5] = ("lower", grip_place, CLOSED, 60, 0.008)
        self.phases[7] = ("up", grip_place + np.array([0, 0, 0.08]), OPEN, 20, 0.02)

    @property
    def done(self) -> bool:
        return self.phase >= len(self.phases)

    def _advance(self, site: np.ndarray) -> None:
        """Moves on past every phase whose waypoint is reached or whose step budget is spent."""
        while not self.done:
            _, target, _, max_steps, tol = self.phases[self.phase]
            reached = target is not None and tol is not None and np.linalg.norm(target - site) < tol
            if not reached and self.phase_steps < max_steps:
                return
            self.phase, self.phase_steps, self.hold, self.integral = self.phase + 1, 0, None, np.zeros(3)
            if not self.done and self.phases[self.phase][0] == "carry":
                self._place_targets()

    def act(self) -> np.ndarray:
        """The next action [7]; after the last phase it holds still with the gripper open."""
        site = self.data.site_xpos[self.site].copy()
        self._advance(site)
        if self.done:
            return np.array([0, 0, 0, 0, 0, 0, OPEN], float)
        name, target, gripper, _, _ = self.phases[self.phase]
        self.phase_steps += 1
        if target is None:  # hold where the phase began
            self.hold = site if self.hold is None else self.hold
            target = self.hold
        # Full speed in free motion, slower near objects (the OSC tracks a 5 cm jump with overshoot), and an
        # integral term: the OSC leaves a centimetre of steady error under a held object's weight.
        gain = 1.0 if name in ("above", "carry", "up") else 0.6
        err = target - site
        self.integral = np.clip(self.integral + INTEGRAL_GAIN * err, -0.5 * POS_SCALE, 0.5 * POS_SCALE)
        move = np.clip((err * gain + self.integral) / POS_SCALE, -1.0, 1.0)
        rot = rotation_error(self.goal_rot, self.data.site_xmat[self.site].reshape(3, 3)) / ROT_SCALE
        return np.concatenate([move, np.clip(rot, -1.0, 1.0), [gripper]])


@dataclasses.dataclass
class Episode:
    """One expert episode: requests before each step and the actions taken."""

    states: np.ndarray  # [T, 8] the request's state before each action
    actions: np.ndarray  # [T, 7]
    success: bool
    prompt: str
    images: dict  # request camera -> uint8 [T, 3, H, W] (empty for a blind env)


def run_expert(env: env_lib.LiberoEnv, trial: int) -> Episode:
    """One episode of the expert from the task's initial state `trial`, until success or the env's cap."""
    request = env.reset(trial)
    expert = WaypointExpert(env)
    states, actions, images = [], [], {k: [] for k in env_lib.CAMERAS if env.config.cameras}
    while True:
        action = expert.act()
        states.append(request["observation/state"])
        for k in images:
            images[k].append(request[f"observation/{k}"].transpose(2, 0, 1))
        actions.append(action)
        result = env.step(action)
        request = result.observation
        if result.done:
            break
    return Episode(states=np.stack(states), actions=np.stack(actions).astype(np.float32), success=result.success,
                   prompt=env.task_prompt, images={k: np.stack(v) for k, v in images.items()})
