"""ACT-style scripted experts for TransferCube and Insertion.

An expert is planned per episode in two passes, as in ACT's data collection:
1. end-effector pass: the same scene (gym-aloha's mocap variant) is driven by piecewise-linear waypoints
   of the two grippers' poses; the arms follow the mocap bodies through weld constraints. No rendering.
2. the joint positions the arms reached (plus the commanded grippers) become the joint-space action
   trajectory [T, 14], replayed in the joint-controlled env that is recorded.
The waypoint timings are ACT's for its 400-step (8 s) episodes, scaled to the episode length.

The end-effector pass starts the mocap targets where the weld constraints already hold at START_ARM_POSE,
so the recorded joints start at the env's start pose and move smoothly (a mocap start off the grippers'
pose made the arms jump by ~0.6 rad in the first steps, a motion no policy can reproduce from one frame).

Demos may be noise-injected (DART-style): the executed command is the planned one plus a smooth random
offset on the arm joints, while the recorded action is the plan, so the data shows how to return to the
planned path from states off it. Two scales: a small one everywhere (grasps and the handover tolerate it),
and a larger one in the free-motion windows only (approaches, transport), where a policy's closed-loop
drift is largest and a perturbation cannot break a grasp.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from priorvla_jax.sim.aloha import env as env_lib
from priorvla_jax.sim.aloha import scenes
from priorvla_jax.sim.episode import Episode

# gym-aloha's nominal mocap start poses; the gripper orientations of the waypoints are defined from them.
_INIT_LEFT = (np.array([-0.31718881, 0.5, 0.29525084]), np.array([1.0, 0, 0, 0]))
_INIT_RIGHT = (np.array([0.31718881, 0.49999888, 0.29525084]), np.array([1.0, 0, 0, 0]))
# ACT's scripted timings are for this many steps; plan() scales them to its horizon.
TIMING_STEPS = 300
# Noise-injected demos: the arm-joint offset follows an AR(1) process with this correlation per step
# (a time constant of ~20 steps = 0.4 s), so a perturbation moves the arm rather than jittering it.
NOISE_CORRELATION = 0.95
# Insertion has 8 mm of play: noise in the meeting and insertion phases (from step 175 of TIMING_STEPS, when
# the peg alignment starts) breaks most episodes, so there it fades out over the 25 steps before.
NOISE_UNTIL = {"transfer_cube": None, "transfer_cube_mirrored": None, "insertion": 175}
NOISE_FADE = 25
# Free-motion windows (TIMING_STEPS units) where the larger window noise applies, ramped over
# NOISE_WINDOW_RAMP steps inside each edge: TransferCube's approach (ending 10 steps before the gripper is
# above the cube at 60) and transport (from 5 steps after it closes at 115 to the meeting at 165; the left
# arm is still moving in). Insertion's approach only (above the objects at 85): after its grasps at 150 the
# peg alignment starts at 175.
NOISE_WINDOWS = {
    "transfer_cube": ((0, 50), (120, 165)),
    "transfer_cube_mirrored": ((0, 50), (120, 165)),
    "insertion": ((0, 75),),
}
NOISE_WINDOW_RAMP = 10
# MuJoCo 3 weld constraints apply little torque by default (torquescale); without raising it the mocap
# cannot hold the wrist's roll and the grippers arrive rotated.
WELD_TORQUE_SCALE = 5.0


def quat_mul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of wxyz quaternions."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def axis_angle_quat(axis, degrees: float) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    half = np.deg2rad(degrees) / 2
    return np.concatenate([[np.cos(half)], np.sin(half) * axis])


@dataclasses.dataclass(frozen=True)
class Waypoint:
    t: int
    xyz: np.ndarray
    quat: np.ndarray
    gripper: float  # normalised: 0 closed, 1 open


def interpolate(waypoints: list[Waypoint], t: float) -> tuple[np.ndarray, np.ndarray, float]:
    """Pose at step t: linear between the surrounding waypoints (quaternion lerp, renormalised)."""
    if t <= waypoints[0].t:
        w = waypoints[0]
        return w.xyz, w.quat, w.gripper
    for a, b in zip(waypoints, waypoints[1:]):
        if a.t <= t <= b.t:
            f = (t - a.t) / (b.t - a.t)
            q = (1 - f) * a.quat + f * b.quat
            return (1 - f) * a.xyz + f * b.xyz, q / np.linalg.norm(q), (1 - f) * a.gripper + f * b.gripper
    w = waypoints[-1]
    return w.xyz, w.quat, w.gripper


def _wp(t, xyz, quat, g):
    return Waypoint(int(t), np.asarray(xyz, float), np.asarray(quat, float), float(g))


def transfer_cube_waypoints(box_xyz: np.ndarray, table_dz: float, horizon: int, start=(_INIT_LEFT, _INIT_RIGHT)
                            ) -> tuple[list, list]:
    """Right gripper picks the cube, lifts it to the meeting point; the left takes it over. start: the
    (xyz, quat) mocap poses of the left and right gripper at t = 0."""
    s = horizon / TIMING_STEPS
    meet = np.array([0.0, 0.5, 0.25 + table_dz])
    pick_q = quat_mul(_INIT_RIGHT[1], axis_angle_quat([0, 1, 0], -60))
    meet_left_q = axis_angle_quat([1, 0, 0], 90)
    left = [
        _wp(0, *start[0], 0),
        _wp(75 * s, meet + [-0.1, 0, -0.02], meet_left_q, 1),  # approach the meeting point
        _wp(175 * s, meet + [0.02, 0, -0.02], meet_left_q, 1),  # move in
        _wp(205 * s, meet + [0.02, 0, -0.02], meet_left_q, 0),  # close
        _wp(240 * s, meet + [-0.1, 0, -0.02], meet_left_q, 0),  # pull left
        _wp(300 * s, meet + [-0.1, 0, -0.02], meet_left_q, 0),
    ]
    right = [
        _wp(0, *start[1], 0),
        _wp(60 * s, box_xyz + [0, 0, 0.08], pick_q, 1),  # above the cube
        _wp(90 * s, box_xyz + [0, 0, -0.015], pick_q, 1),  # down
        _wp(115 * s, box_xyz + [0, 0, -0.015], pick_q, 0),  # close
        _wp(140 * s, meet + [0.05, 0, 0], pick_q, 0),  # to the meeting point
        _wp(160 * s, meet, pick_q, 0),
        _wp(205 * s, meet, pick_q, 0),
        _wp(225 * s, meet, pick_q, 1),  # open once the left holds it
        _wp(255 * s, meet + [0.1, 0, 0], pick_q, 1),  # move away
        _wp(300 * s, meet + [0.1, 0, 0], pick_q, 1),
    ]
    return left, right


def transfer_cube_mirrored_waypoints(box_xyz: np.ndarray, table_dz: float, horizon: int,
                                     start=(_INIT_LEFT, _INIT_RIGHT)) -> tuple[list, list]:
    """TransferCube with the arms' roles swapped: the left gripper picks the cube (on the left half) and
    lifts it to the meeting point; the right takes it over. Timings are TransferCube's."""
    s = horizon / TIMING_STEPS
    meet = np.array([0.0, 0.5, 0.25 + table_dz])
    pick_q = quat_mul(_INIT_LEFT[1], axis_angle_quat([0, 1, 0], 60))
    # The receiving gripper, rotated about x as the left's in TransferCube, closes at the meeting point
    # itself: the left holds the cube ~2 cm higher than the right does in TransferCube, and TransferCube's
    # 2 cm lower approach pushed it out of the left's fingers in 2 of 3 Hard episodes (measured: any x
    # offset in [-2, 2] cm at this height hands over in 9/9 Easy + Hard episodes, +4 cm in none).
    meet_right_q = axis_angle_quat([1, 0, 0], 90)
    right = [
        _wp(0, *start[1], 0),
        _wp(75 * s, meet + [0.1, 0, 0], meet_right_q, 1),  # approach the meeting point
        _wp(175 * s, meet, meet_right_q, 1),  # move in
        _wp(205 * s, meet, meet_right_q, 0),  # close
        _wp(240 * s, meet + [0.1, 0, 0], meet_right_q, 0),  # pull right
        _wp(300 * s, meet + [0.1, 0, 0], meet_right_q, 0),
    ]
    left = [
        _wp(0, *start[0], 0),
        _wp(60 * s, box_xyz + [0, 0, 0.08], pick_q, 1),  # above the cube
        _wp(90 * s, box_xyz + [0, 0, -0.015], pick_q, 1),  # down
        _wp(115 * s, box_xyz + [0, 0, -0.015], pick_q, 0),  # close
        _wp(140 * s, meet + [-0.05, 0, 0], pick_q, 0),  # to the meeting point
        _wp(160 * s, meet, pick_q, 0),
        _wp(205 * s, meet, pick_q, 0),
        _wp(225 * s, meet, pick_q, 1),  # open once the right holds it
        _wp(255 * s, meet + [-0.1, 0, 0], pick_q, 1),  # move away
        _wp(300 * s, meet + [-0.1, 0, 0], pick_q, 1),
    ]
    return left, right


# Final gripper x offsets from the meeting point. ACT's 0.05 puts the peg tip exactly at the pin's end
# (peg half-length 0.06 + pin half-length 0.04 = 0.1 apart), so any grasp offset missed it; 0.035 goes
# 3 cm deeper.
_INSERT_X = 0.035


def insertion_waypoints(peg_xyz: np.ndarray, socket_xyz: np.ndarray, table_dz: float, horizon: int,
                        start=(_INIT_LEFT, _INIT_RIGHT)) -> tuple[list, list]:
    """Left picks the socket, right picks the peg; they meet and the peg goes into the socket."""
    s = horizon / TIMING_STEPS
    meet = np.array([0.0, 0.5, 0.15 + table_dz])
    lift_right = 0.00715
    left_q = quat_mul(_INIT_LEFT[1], axis_angle_quat([0, 1, 0], 60))
    right_q = quat_mul(_INIT_RIGHT[1], axis_angle_quat([0, 1, 0], -60))
    left = [
        _wp(0, *start[0], 0),
        _wp(85 * s, socket_xyz + [0, 0, 0.08], left_q, 1),
        _wp(120 * s, socket_xyz + [0, 0, -0.03], left_q, 1),
        _wp(150 * s, socket_xyz + [0, 0, -0.03], left_q, 0),
        _wp(200 * s, meet + [-0.1, 0, 0], left_q, 0),
        _wp(250 * s, meet + [-_INSERT_X, 0, 0], left_q, 0),
        _wp(300 * s, meet + [-_INSERT_X, 0, 0], left_q, 0),
    ]
    right = [
        _wp(0, *start[1], 0),
        _wp(85 * s, peg_xyz + [0, 0, 0.08], right_q, 1),
        _wp(120 * s, peg_xyz + [0, 0, -0.03], right_q, 1),
        _wp(150 * s, peg_xyz + [0, 0, -0.03], right_q, 0),
        _wp(200 * s, meet + [0.1, 0, lift_right], right_q, 0),
        _wp(250 * s, meet + [_INSERT_X, 0, lift_right], right_q, 0),
        _wp(300 * s, meet + [_INSERT_X, 0, lift_right], right_q, 0),
    ]
    return left, right


class PegAlignment:
    """Feedback on the peg's line of approach, added to the right gripper's waypoints.

    The peg (2 cm square) enters the socket's 3.6 cm square tube with 8 mm of play, and where the gripper
    holds it varies by several millimetres with the grasp; open-loop, the peg's tip catches the socket's rim
    in about 1 episode in 5, pivots in the fingers and never reaches the pin. From the meeting phase on, the
    peg's centre is steered onto the socket's axis (y, z in the socket's frame) by an integral controller on
    the mocap target; the insertion itself (x) stays scripted. The planner reads object poses from the
    simulator; the recorded trajectory is still plain joint commands.
    """

    GAIN = 0.15  # fraction of the remaining error corrected per step

    def __init__(self, start: int):
        self.start = start  # the step the meeting phase starts (start_step in the expert's plan)
        self.correction = np.zeros(3)

    @staticmethod
    def start_step(horizon: int) -> int:
        """The meeting phase's start in the expert's plan: 175 of TIMING_STEPS."""
        return int(175 * horizon / TIMING_STEPS)

    def update(self, t: int, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """(left, right) offsets on the mocap targets at step t: the right's correction."""
        if t >= self.start:
            peg, socket = data.qpos[16:19], data.qpos[23:30]
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, socket[3:])
            rot = rot.reshape(3, 3)
            offset = rot.T @ (peg - socket[:3])  # peg centre in the socket's frame; the axis is x
            offset[0] = 0.0
            self.correction -= self.GAIN * (rot @ offset)
        return np.zeros(3), self.correction


def start_mocap(model: mujoco.MjModel, data: mujoco.MjData) -> list[tuple[np.ndarray, np.ndarray]]:
    """Puts the mocap bodies where the welds hold the grippers as they are (after mj_forward); returns
    those poses [(xyz, wxyz)] x 2, the start of the waypoints."""
    start = weld_satisfied_mocap_poses(model, data)
    for i, (xyz, quat) in enumerate(start):
        data.mocap_pos[i], data.mocap_quat[i] = xyz, quat
    return start


def weld_satisfied_mocap_poses(model: mujoco.MjModel, data: mujoco.MjData) -> list[tuple[np.ndarray, np.ndarray]]:
    """[(xyz, wxyz)] per weld (left, right): the mocap pose at which the weld holds the gripper where it is.

    MuJoCo's weld keeps body2's pose equal to body1's pose composed with the weld's relpose
    (eq_data[3:6] position, eq_data[6:10] quaternion); body1 is the mocap body, body2 the gripper link.
    """
    out = []
    for i in range(model.neq):
        if model.eq_type[i] != mujoco.mjtEq.mjEQ_WELD:
            continue
        gripper = model.eq_obj2id[i]
        rel_pos, rel_quat = model.eq_data[i, 3:6], model.eq_data[i, 6:10]
        quat = quat_mul(data.xquat[gripper], rel_quat * np.array([1, -1, -1, -1]))
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, quat)
        out.append((data.xpos[gripper] - rot.reshape(3, 3) @ rel_pos, quat / np.linalg.norm(quat)))
    if len(out) != 2:
        raise ValueError(f"expected the two mocap welds of gym-aloha's end-effector scene, found {len(out)}")
    return out


def ee_model(task: str, scene: scenes.SceneSample) -> mujoco.MjModel:
    """gym-aloha's mocap (end-effector) variant of `task` in `scene`, with the welds' torque raised."""
    model = scenes.build_model(task, "ee", scene)
    model.eq_data[:, 10] = WELD_TORQUE_SCALE
    return model


def nominal_waypoints(task: str, poses: np.ndarray, table_dz: float, horizon: int, start) -> tuple[list, list]:
    """(left, right) waypoints of `task`'s expert for object poses [n_objects, 7] (as placed, or as they
    are now) and mocap start poses `start` [(xyz, wxyz)] x 2."""
    if task == "transfer_cube":
        return transfer_cube_waypoints(poses[0, :3], table_dz, horizon, start)
    if task == "transfer_cube_mirrored":
        return transfer_cube_mirrored_waypoints(poses[0, :3], table_dz, horizon, start)
    return insertion_waypoints(poses[0, :3], poses[1, :3], table_dz, horizon, start)


def track(model: mujoco.MjModel, data: mujoco.MjData, left: list, right: list, steps: range, feedback=None
          ) -> np.ndarray:
    """The end-effector pass: drives the mocap bodies along the waypoints for `steps` (feedback, if given,
    adds per-step offsets: feedback.update(t, data) -> (left [3], right [3])) and returns the joint-space
    actions [len(steps), 14]: the arm joints reached each step and the commanded grippers."""
    n_sub = int(round(env_lib.CONTROL_DT / model.opt.timestep))
    actions = np.zeros((len(steps), 14), np.float32)
    for i, t in enumerate(steps):
        (lx, lq, lg), (rx, rq, rg) = interpolate(left, t), interpolate(right, t)
        if feedback is not None:
            dl, dr = feedback.update(t, data)
            lx, rx = lx + dl, rx + dr
        data.mocap_pos[0], data.mocap_quat[0] = lx, lq
        data.mocap_pos[1], data.mocap_quat[1] = rx, rq
        lc, rc = env_lib.unnormalize_gripper(lg), env_lib.unnormalize_gripper(rg)
        data.ctrl[:] = [lc, -lc, rc, -rc]
        mujoco.mj_step(model, data, nstep=n_sub)
        # The joints reached this step become the joint command; grippers are the commanded ones.
        actions[i] = np.concatenate([data.qpos[:6], [lg], data.qpos[8:14], [rg]])
    return actions


def plan(task: str, seed: int, scene: scenes.SceneSample, horizon: int = env_lib.MAX_STEPS) -> np.ndarray:
    """Joint-space action trajectory [horizon, 14] for episode `seed` of `task` in `scene`.

    Runs the end-effector pass (physics only) in the same scene as the joint env: same object poses, table
    height and distractors.
    """
    seed = env_lib.check_seed(seed)
    model = ee_model(task, scene)
    data = mujoco.MjData(model)
    poses = env_lib.place_objects(env_lib.sample_object_poses(task, seed), scene.table_dz)
    data.qpos[:16] = env_lib.START_ARM_POSE
    data.qpos[16:] = poses.ravel()
    closed = env_lib.GRIPPER_POSITION_RANGE[0]
    data.ctrl[:] = [closed, -closed, closed, -closed]
    mujoco.mj_forward(model, data)
    start = start_mocap(model, data)
    left, right = nominal_waypoints(task, poses, scene.table_dz, horizon, start)
    align = PegAlignment(PegAlignment.start_step(horizon)) if task == "insertion" else None
    return track(model, data, left, right, range(horizon), align)


ARM_JOINTS = np.r_[0:6, 7:13]  # the 12 arm joints of an action [14] (grippers at 6 and 13)


def noise_envelope(task: str, steps: int, scale: float, window_scale: float = 0.0) -> np.ndarray:
    """[steps] standard deviation (rad) of the arm-joint noise per step: `scale` everywhere, faded out over
    NOISE_FADE steps before the task's precise phase (NOISE_UNTIL), and at least `window_scale` inside the
    task's free-motion windows (NOISE_WINDOWS, ramped over NOISE_WINDOW_RAMP steps at their edges)."""
    s = steps / TIMING_STEPS
    t = np.arange(steps) / s  # in TIMING_STEPS units
    floor = np.full(steps, float(scale))
    if NOISE_UNTIL[task] is not None:
        floor *= np.clip((NOISE_UNTIL[task] - t) / NOISE_FADE, 0.0, 1.0)
    window = np.zeros(steps)
    for a, b in NOISE_WINDOWS[task]:
        # A window from the episode's start is on from its first step (the arm starts still; no ramp).
        up = np.clip((t - a) / NOISE_WINDOW_RAMP, 0.0, 1.0) if a > 0 else 1.0
        window = np.maximum(window, np.minimum(up, np.clip((b - t) / NOISE_WINDOW_RAMP, 0.0, 1.0)))
    return np.maximum(floor, window_scale * window)


def joint_noise(task: str, seed: int, steps: int, scale: float, window_scale: float = 0.0) -> np.ndarray:
    """[steps, 14] smooth offsets on the arm joints (0 on the grippers): a stationary AR(1) process with
    unit standard deviation and correlation NOISE_CORRELATION per step, seeded by the episode, times
    noise_envelope(task, steps, scale, window_scale)."""
    rng = np.random.default_rng([seed, 0x6E6F697365])
    rho = NOISE_CORRELATION
    out = np.zeros((steps, 14))
    x = rng.normal(size=len(ARM_JOINTS))
    for t in range(steps):
        x = rho * x + np.sqrt(1 - rho**2) * rng.normal(size=len(ARM_JOINTS))
        out[t, ARM_JOINTS] = x
    return out * noise_envelope(task, steps, scale, window_scale)[:, None]


def run_expert(env: env_lib.AlohaSimEnv, seed: int, *, stop_on_success: bool = False, noise: float = 0.0,
               window_noise: float = 0.0) -> Episode:
    """Plan and replay the expert in `env` for episode `seed`, recording every request and action.

    noise: standard deviation (rad) of the smooth offset added to the executed arm-joint commands; the
    recorded actions stay the plan's (see the module docstring). 0 (and window_noise 0) replays the plan
    exactly.
    window_noise: the offset's standard deviation in the task's free-motion windows (NOISE_WINDOWS), if
    larger than `noise`.
    """
    obs = env.reset(seed)
    actions = plan(env.config.task, seed, env.scene, env.config.max_steps)
    task = env.config.task
    offsets = (joint_noise(task, seed, len(actions), noise, window_noise) if max(noise, window_noise) > 0
               else np.zeros_like(actions))
    states, images, taken = [], {c: [] for c in env.config.cameras}, []
    success = False
    for a, offset in zip(actions, offsets):
        states.append(obs["state"])
        for c, img in obs["images"].items():
            images[c].append(img)
        taken.append(a)
        res = env.step(a + offset)
        obs, success = res.observation, success or res.success
        if (stop_on_success and success) or env.t >= env.config.max_steps:
            break
    return Episode(seed=int(seed), states=np.stack(states), actions=np.stack(taken),
                   images={c: np.stack(v) for c, v in images.items()}, prompt=env.config.task_prompt,
                   success=success, max_reward=env.max_reward)
