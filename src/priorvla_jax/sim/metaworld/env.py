"""A seeded, headless Meta-World task behind `metaworld` policy requests (the protocol of `AlohaSimEnv`).

The env is Meta-World's own task class (its physics, object / goal randomisation, reward and success check)
with the goal observable, random layouts drawn from `env.seed(seed)` (never a global or OS stream), and
its MJCF compiled through `scenes.build_model` (Hard appearances). Rendering uses our own MuJoCo renderer
for the requested cameras only, with shadows and multisampling off (15 ms instead of 119 ms a 112-px frame
on Mesa's CPU rasteriser); the corner cameras render upside down and are turned upright.

The policy sees images and proprioception only. Requests:
  {"state": float32 [4] (hand xyz in m, gripper opening in [0, 1]), "images": {cam: uint8 [3, H, W]},
   "prompt": str}
Actions [4] = [dx, dy, dz, gripper] in [-1, 1] (Meta-World's: hand motion per step, 1 = close). The full
observation [39] (object and goal poses) stays inside the env, for the scripted experts.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from priorvla_jax.errors import SettingError
from priorvla_jax.sim.episode import StepResult, check_seed
from priorvla_jax.sim.metaworld import scenes, tasks
from priorvla_jax.sim.renderers import Renderers

# Request camera names -> Meta-World's MJCF cameras.
CAMERAS = {"corner": "corner", "corner2": "corner2", "corner3": "corner3", "topview": "topview",
           "gripper": "gripperPOV", "behind_gripper": "behindGripper"}
# These render rotated by 180 degrees (Meta-World's camera frames); both image axes are flipped back.
_UPSIDE_DOWN = {"corner", "corner2", "corner3"}
STATE_DIM = 4
ACTION_DIM = 4
CONTROL_HZ = 80  # one step = Meta-World's frame_skip of 5 MuJoCo steps of 2.5 ms
# Episode cap: Meta-World's is 500 steps; its scripted policies succeed in 75 steps on average (at most
# ~140), so 200 leaves a policy more than twice the expert's time at a third of a failure's cost.
MAX_STEPS = 200


@dataclasses.dataclass(frozen=True)
class MetaWorldConfig:
    """One Meta-World task: scene, cameras, image size and episode length.

    Attributes:
        task: a Meta-World task name without "-v3" (tasks.all_tasks()), e.g. "drawer-open".
        cameras: which cameras to render (names of env.CAMERAS, order kept); () renders nothing.
        height: image height of every camera.
        width: image width of every camera.
        scene: Easy (stock) / Hard and which appearance pool.
        max_steps: episode cap (at most Meta-World's 500).
        prompt: task prompt in every request; None = the task's sentence (tasks.prompt).
    """

    task: str = "drawer-open"
    cameras: tuple[str, ...] = ("corner",)
    height: int = 112
    width: int = 112
    scene: scenes.SceneConfig = scenes.SceneConfig()
    max_steps: int = MAX_STEPS
    prompt: str | None = None

    def __post_init__(self):
        tasks.check_task(self.task)
        unknown = [c for c in self.cameras if c not in CAMERAS]
        if unknown or len(set(self.cameras)) != len(self.cameras):
            raise SettingError(f"MetaWorldConfig.cameras must be distinct names from {tuple(CAMERAS)}, got {self.cameras}")
        if self.height < 8 or self.width < 8:
            raise SettingError(f"MetaWorldConfig image size must be at least 8x8, got {self.height}x{self.width}")
        if not 1 <= self.max_steps <= 500:
            raise SettingError(f"MetaWorldConfig.max_steps must be in 1..500 (Meta-World's cap), got {self.max_steps}")

    @property
    def task_prompt(self) -> str:
        return self.prompt if self.prompt is not None else tasks.prompt(self.task)


def _task_class(task: str):
    """Meta-World's class for `task`, loading its MJCF through scenes.build_model with the scene set on it."""
    from metaworld.env_dict import ALL_V3_ENVIRONMENTS

    base = ALL_V3_ENVIRONMENTS[task + tasks.VERSION_SUFFIX]

    def _initialize_simulation(self):
        model = scenes.build_model(self.fullpath, getattr(self, "_priorvla_scene", scenes.SceneSample("easy", "train")))
        return model, mujoco.MjData(model)

    return type(base.__name__, (base,), {"_initialize_simulation": _initialize_simulation})


def make_fast(model: mujoco.MjModel) -> None:
    """Render settings that cut a 112-px frame from ~119 ms to ~15 ms without changing the physics."""
    model.light_castshadow[:] = 0
    model.vis.quality.offsamples = 0
    model.vis.quality.shadowsize = 0


class MetaWorldEnv:
    """reset(seed) -> request; step(action[4]) -> StepResult (success = Meta-World's info["success"])."""

    def __init__(self, config: MetaWorldConfig = MetaWorldConfig()):
        self.config = config
        self.scene: scenes.SceneSample | None = None
        self.seed: int | None = None
        self.t = 0
        self.max_reward = 0  # the ALOHA protocol's field: 1 once the task has succeeded, else 0
        self.full_obs: np.ndarray | None = None  # Meta-World's [39] observation (goal visible): experts only
        self._env = None
        self._renderers: Renderers | None = None

    @property
    def model(self) -> mujoco.MjModel:
        return self._env.model

    @property
    def data(self) -> mujoco.MjData:
        return self._env.data

    # --- episode ---
    def reset(self, seed: int) -> dict:
        """Start episode `seed`: the layout (Meta-World's rand_vec) and the Hard scene are functions of it."""
        self.seed = check_seed(seed)
        self.scene = scenes.sample_scene(self.config.scene, self.seed)
        if self._env is None:
            cls = _task_class(self.config.task)
            cls._priorvla_scene = self.scene
            self._env = cls()
            self._env._partially_observable = False  # the experts read the goal; requests never carry it
            # The observation space is cached for the observability at construction, and every step clips
            # the observation to it: left as it is, it zeroes the goal after the first step (Meta-World's
            # set_task drops it the same way when the observability changes).
            self._env.__dict__.pop("sawyer_observation_space", None)
            self._env._freeze_rand_vec = False
            self._env.seeded_rand_vec = True
            self._env._set_task_called = True
            self._env._set_task_inner()
            self._new_renderers()
        elif self.config.scene.mode == "hard":
            # A new appearance: recompile (no physics changes, so qpos layout and ids stay the stock ones).
            model = scenes.build_model(self._env.fullpath, self.scene)
            self._env.model, self._env.data = model, mujoco.MjData(model)
            self._env.reset_mocap_welds()  # the one model change Meta-World's __init__ makes (checked in tests)
            self._new_renderers()
        self._env.seed(self.seed)
        obs, _ = self._env.reset()
        self.full_obs = obs
        self.t, self.max_reward = 0, 0
        return self.observation()

    def step(self, action, observe: bool = True) -> StepResult:
        """action: [4] in [-1, 1] (see module docstring). Returns the next request (None unless observe: nothing is
        rendered), reward and flags."""
        if self._env is None or self.full_obs is None:
            raise RuntimeError("MetaWorldEnv.step called before reset(seed)")
        if self.t >= self.config.max_steps:
            raise RuntimeError(f"episode over: {self.config.max_steps} steps done; call reset(seed)")
        a = np.asarray(action, dtype=np.float64)
        if a.shape != (ACTION_DIM,) or not np.all(np.isfinite(a)):
            raise ValueError(f"action must be a finite [{ACTION_DIM}] array, got shape {a.shape}")
        obs, _, _, _, info = self._env.step(np.clip(a, -1.0, 1.0).astype(np.float32))
        self.full_obs = obs
        self.t += 1
        success = bool(info["success"])
        self.max_reward = max(self.max_reward, int(success))
        return StepResult(self.observation() if observe else None, int(success), success, success or self.t >= self.config.max_steps)

    # --- observations ---
    def state(self) -> np.ndarray:
        """[4] hand xyz (m) and gripper opening ([0, 1]): Meta-World's proprioception."""
        return self.full_obs[:STATE_DIM].astype(np.float32)

    @staticmethod
    def _upright(camera: str, image: np.ndarray) -> np.ndarray:
        return image[::-1, ::-1] if camera in _UPSIDE_DOWN else image

    def render(self) -> dict[str, np.ndarray]:
        """{camera: uint8 [3, H, W]} for the configured cameras, upright."""
        return {c: np.ascontiguousarray(self._upright(c, self._renderers.render(self.data, CAMERAS[c])).transpose(2, 0, 1))
                for c in self.config.cameras}

    def render_view(self, camera: str, height: int, width: int) -> np.ndarray:
        """One camera at another size than the policy's, uint8 [H, W, 3] (e.g. rollout videos to watch)."""
        if camera not in CAMERAS:
            raise ValueError(f"unknown camera {camera!r}; cameras: {list(CAMERAS)}")
        if self._env is None:
            raise RuntimeError("MetaWorldEnv.render_view called before reset(seed)")
        return np.ascontiguousarray(self._upright(camera, self._renderers.render_view(self.data, CAMERAS[camera], height,
                                                                                     width)))

    def observation(self) -> dict:
        return {"state": self.state(), "images": self.render(), "prompt": self.config.task_prompt}

    def close(self) -> None:
        self._close_renderers()
        if self._env is not None:
            self._env.close()
            self._env = None

    def _close_renderers(self) -> None:
        if self._renderers is not None:
            self._renderers.close()
            self._renderers = None

    def _new_renderers(self) -> None:
        make_fast(self.model)
        if self._renderers is None:
            self._renderers = Renderers(self.model, self.config.height, self.config.width,
                                        enabled=bool(self.config.cameras))
        else:  # a recompiled (Hard) scene: the same GL context
            self._renderers.bind(self.model)
