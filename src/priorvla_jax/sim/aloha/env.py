"""A fast, headless, explicitly seeded wrapper over gym-aloha's TransferCube and Insertion tasks.

It loads gym-aloha's MJCF scenes (through `scenes.build_model`, which also applies Hard randomisation),
drives them with gym-aloha's action convention and scores them with its reward ladder, but with raw MuJoCo
bindings instead of dm_control so that it renders only the requested cameras, with shadows and
multisampling off (~20x faster than the stock env).

Seeding: gym-aloha passes object poses through a module-level global and reset(seed=None) draws from OS
entropy; here every reset takes an explicit seed, which fixes the object poses (gym-aloha's own samplers,
seeded) and the Hard scene.

Actions [14] = [left joints 6, left gripper, right joints 6, right gripper]: absolute joint positions and
normalised gripper positions (0 closed, 1 open). Observations are requests in the `aloha` policy's format:
  {"state": float32 [14] (same layout, measured), "images": {cam: uint8 [3, H, W]}, "prompt": str}.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from priorvla_jax.errors import SettingError
from priorvla_jax.sim.aloha import scenes
from priorvla_jax.sim.episode import StepResult, check_seed  # noqa: F401  (ALOHA's users read env.check_seed)
from priorvla_jax.sim.renderers import Renderers

CONTROL_HZ = 50  # one step is 20 ms of gym-aloha's physics
CONTROL_DT = 1 / CONTROL_HZ
# Episode length: ACT's and LeRobot's evaluations of these tasks run 400 steps (8 s); gym-aloha registers
# 300, which left a policy slightly slower than the expert no time to finish. The experts' timings scale
# with it (experts.TIMING_STEPS).
MAX_STEPS = 400
MAX_REWARD = 4
# The aloha policy's camera names -> the cameras in gym-aloha's MJCF.
CAMERAS = {"cam_high": "top", "cam_left_wrist": "left_wrist", "cam_right_wrist": "right_wrist"}
PROMPTS = {"transfer_cube": "Transfer the cube.", "insertion": "Insert the peg into the socket.",
           "transfer_cube_mirrored": "Hand the cube to the right arm."}
# Initial arm qpos [16] (gym-aloha's START_ARM_POSE: per arm 6 joints + 2 fingers).
START_ARM_POSE = np.array([0, -0.96, 1.16, 0, -0.3, 0, 0.02239, -0.02239] * 2)
GRIPPER_POSITION_RANGE = (0.01844, 0.05800)  # puppet finger position closed / open (m)


def normalize_gripper(x):
    return (x - GRIPPER_POSITION_RANGE[0]) / (GRIPPER_POSITION_RANGE[1] - GRIPPER_POSITION_RANGE[0])


def unnormalize_gripper(x):
    return x * (GRIPPER_POSITION_RANGE[1] - GRIPPER_POSITION_RANGE[0]) + GRIPPER_POSITION_RANGE[0]


@dataclasses.dataclass(frozen=True)
class SimConfig:
    """One simulated ALOHA task: scene, cameras and episode length.

    Attributes:
        task: "transfer_cube" or "insertion".
        cameras: which of the aloha policy's cameras to render (order kept); () renders nothing.
        height: image height of every camera.
        width: image width of every camera.
        scene: Easy / Hard and which appearance pool.
        max_steps: episode cap (400 steps = 8 s at 50 Hz, as ACT and LeRobot evaluate; gym-aloha registers 300).
        prompt: task prompt in every request; None = the task's default.
    """

    task: str = "transfer_cube"
    cameras: tuple[str, ...] = tuple(CAMERAS)
    height: int = 224
    width: int = 224
    scene: scenes.SceneConfig = scenes.SceneConfig()
    max_steps: int = MAX_STEPS
    prompt: str | None = None

    def __post_init__(self):
        if self.task not in scenes.TASKS:
            raise SettingError(f"SimConfig.task must be one of {scenes.TASKS}, got {self.task!r}")
        unknown = [c for c in self.cameras if c not in CAMERAS]
        if unknown or len(set(self.cameras)) != len(self.cameras):
            raise SettingError(f"SimConfig.cameras must be distinct names from {tuple(CAMERAS)}, got {self.cameras}")
        if self.height < 8 or self.width < 8:
            raise SettingError(f"SimConfig image size must be at least 8x8, got {self.height}x{self.width}")
        if self.max_steps < 1:
            raise SettingError(f"SimConfig.max_steps must be positive, got {self.max_steps}")

    @property
    def task_prompt(self) -> str:
        return self.prompt if self.prompt is not None else PROMPTS[self.task]


def sample_object_poses(task: str, seed: int) -> np.ndarray:
    """Initial task object poses [n_objects, 7] (xyz, wxyz quat) on the stock table, from gym-aloha's own
    samplers with an explicit seed (never its global / OS entropy)."""
    from gym_aloha.utils import sample_box_pose, sample_insertion_pose

    if task == "transfer_cube":
        return np.asarray(sample_box_pose(seed), float)[None]
    if task == "transfer_cube_mirrored":  # TransferCube's sampler, mirrored onto the left half (x -> -x)
        pose = np.asarray(sample_box_pose(seed), float)[None]
        pose[:, 0] *= -1
        return pose
    return np.stack(sample_insertion_pose(seed)).astype(float)


def make_fast(model: mujoco.MjModel) -> None:
    """Render settings that cut a 3-camera step from ~200 ms to ~10 ms without changing the physics."""
    model.light_castshadow[:] = 0
    model.vis.quality.offsamples = 0


class _Contacts:
    """Geom-name contact checks of gym-aloha's reward ladders, with ids resolved once."""

    def __init__(self, model: mujoco.MjModel, task: str):
        gid = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, n)  # noqa: E731
        self.task = task
        self.left_finger = gid("vx300s_left/10_left_gripper_finger")
        self.right_finger = gid("vx300s_right/10_right_gripper_finger")
        self.table = gid("table")
        if task in ("transfer_cube", "transfer_cube_mirrored"):
            self.box = gid("red_box")
        else:
            self.peg, self.pin = gid("red_peg"), gid("pin")
            self.socket = {gid(f"socket-{i}") for i in range(1, 5)}

    def reward(self, data: mujoco.MjData) -> int:
        pairs = {(int(c.geom1), int(c.geom2)) for c in data.contact[: data.ncon]}
        pairs |= {(b, a) for a, b in pairs}
        touch = lambda a, b: (a, b) in pairs  # noqa: E731
        if self.task == "transfer_cube":
            right, left, table = touch(self.box, self.right_finger), touch(self.box, self.left_finger), touch(self.box, self.table)
            # Ladder as in gym-aloha: 4 = the left gripper holds the cube off the table.
            return 4 if left and not table else 3 if left else 2 if right and not table else 1 if right else 0
        if self.task == "transfer_cube_mirrored":
            right, left, table = touch(self.box, self.right_finger), touch(self.box, self.left_finger), touch(self.box, self.table)
            # The same ladder with the arms swapped: 4 = the right gripper holds the cube off the table.
            return 4 if right and not table else 3 if right else 2 if left and not table else 1 if left else 0
        left = any(touch(s, self.left_finger) for s in self.socket)
        right = touch(self.peg, self.right_finger)
        peg_table = touch(self.peg, self.table)
        socket_table = any(touch(s, self.table) for s in self.socket)
        if touch(self.peg, self.pin):
            return 4
        if any(touch(self.peg, s) for s in self.socket) and not peg_table and not socket_table:
            return 3
        if left and right:
            return 2 if not peg_table and not socket_table else 1
        return 0


class AlohaSimEnv:
    """Joint-position-controlled gym-aloha task. reset(seed) -> request; step(action) -> StepResult."""

    def __init__(self, config: SimConfig = SimConfig()):
        self.config = config
        self.model: mujoco.MjModel | None = None
        self.data: mujoco.MjData | None = None
        self.scene: scenes.SceneSample | None = None
        self.seed: int | None = None
        self.t = 0
        self.max_reward = 0
        self._renderers: Renderers | None = None
        self._n_substeps = 0

    # --- episode ---
    def reset(self, seed: int) -> dict:
        """Start episode `seed`: object poses and (in Hard) the scene are functions of the seed alone."""
        self.seed = check_seed(seed)
        poses = sample_object_poses(self.config.task, self.seed)
        self.scene = scenes.sample_scene(self.config.scene, self.seed, poses[:, :2])
        # Easy's model never changes: build it once. Hard recompiles (textures, bodies) every episode.
        if self.model is None or self.config.scene.mode == "hard":
            self._load(scenes.build_model(self.config.task, "joint", self.scene))
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[:16] = START_ARM_POSE
        d.ctrl[:] = START_ARM_POSE
        d.qpos[16:] = place_objects(poses, self.scene.table_dz).ravel()
        mujoco.mj_forward(m, d)
        self.t, self.max_reward = 0, 0
        return self.observation()

    def step(self, action, observe: bool = True) -> StepResult:
        """action: [14] (see module docstring). Returns the next request (None unless observe: nothing is rendered),
        reward (0..4) and flags."""
        if self.data is None:
            raise RuntimeError("AlohaSimEnv.step called before reset(seed)")
        if self.t >= self.config.max_steps:
            raise RuntimeError(f"episode over: {self.config.max_steps} steps done; call reset(seed)")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (14,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be a finite [14] array, got shape {a.shape}")
        lg, rg = unnormalize_gripper(a[6]), unnormalize_gripper(a[13])
        self.data.ctrl[:] = np.concatenate([a[:6], [lg, -lg], a[7:13], [rg, -rg]])
        mujoco.mj_step(self.model, self.data, nstep=self._n_substeps)
        self.t += 1
        reward = self._contacts.reward(self.data)
        self.max_reward = max(self.max_reward, reward)
        success = reward == MAX_REWARD
        return StepResult(self.observation() if observe else None, reward, success, success or self.t >= self.config.max_steps)

    # --- observations ---
    def state(self) -> np.ndarray:
        """[14] measured joints and normalised gripper positions."""
        q = self.data.qpos
        return np.concatenate([q[:6], [normalize_gripper(q[6])], q[8:14], [normalize_gripper(q[14])]]).astype(np.float32)

    def render(self) -> dict[str, np.ndarray]:
        """{aloha camera name: uint8 [3, H, W]} for the configured cameras only."""
        return {cam: np.ascontiguousarray(self._renderers.render(self.data, CAMERAS[cam]).transpose(2, 0, 1))
                for cam in self.config.cameras}

    def render_view(self, camera: str, height: int, width: int) -> np.ndarray:
        """One camera at another size than the policy's, uint8 [H, W, 3] (e.g. rollout videos to watch)."""
        if camera not in CAMERAS:
            raise ValueError(f"unknown camera {camera!r}; cameras: {list(CAMERAS)}")
        if self.data is None:
            raise RuntimeError("AlohaSimEnv.render_view called before reset(seed)")
        return self._renderers.render_view(self.data, CAMERAS[camera], height, width)

    def observation(self) -> dict:
        return {"state": self.state(), "images": self.render(), "prompt": self.config.task_prompt}

    def finger_points(self) -> np.ndarray:
        """[2, 3] world position (m) midway between the frames of each arm's two finger bodies (left arm,
        right arm): where the gripper closes, up to a fixed offset of the frames from the finger pads."""
        return np.stack([(self.data.xpos[a] + self.data.xpos[b]) / 2 for a, b in self._finger_bodies])

    def object_poses(self) -> np.ndarray:
        """Current task object poses [n_objects, 7]."""
        return self.data.qpos[16:].reshape(-1, 7).copy()

    def close(self) -> None:
        if self._renderers is not None:
            self._renderers.close()
            self._renderers = None

    def _load(self, model: mujoco.MjModel) -> None:
        make_fast(model)
        self.model, self.data = model, mujoco.MjData(model)
        self._n_substeps = int(round(CONTROL_DT / model.opt.timestep))
        self._contacts = _Contacts(model, self.config.task)
        bid = lambda n: mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n)  # noqa: E731
        self._finger_bodies = [(bid(f"vx300s_{arm}/left_finger_link"), bid(f"vx300s_{arm}/right_finger_link"))
                               for arm in ("left", "right")]
        if self._renderers is None:
            self._renderers = Renderers(model, self.config.height, self.config.width, enabled=bool(self.config.cameras))
        else:  # a recompiled (Hard) scene: the same GL context
            self._renderers.bind(model)


def place_objects(poses: np.ndarray, table_dz: float) -> np.ndarray:
    """Object poses [n, 7] moved with the table (Hard's height perturbation)."""
    out = np.array(poses, float)
    out[:, 2] += table_dz
    return out
