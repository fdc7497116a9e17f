"""Scene variants of gym-aloha's bimanual ViperX tasks: Easy (the stock clean scene) and Hard.

Hard mirrors RoboTwin 2.0's Hard mode: background and table appearance randomised (colour sets and
procedural textures), lighting randomised (with a small rate of extreme lighting), 1-5 static distractor
objects on the table kept clear of the task objects and the arms' workspace, and the table height perturbed
by up to 3 cm with the task objects moved with it.

Each randomised factor draws from one of two disjoint pools, "train" and "eval", so an evaluation in the
eval pool is out of distribution for a policy trained on train-pool demos. A scene is a pure function of
(config, seed, task object poses): a list of seeds defines a set of episodes exactly.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Literal

import mujoco
import numpy as np

# The benchmark-independent Hard-scene pieces (the pools, the scene settings, lights, distractors), named here
# because ALOHA's code and its users read them as scenes.<name>.
from priorvla_jax.sim.appearance import (  # noqa: F401
    COLOUR_SETS,
    DISTRACTOR_SHAPES,
    LIGHTS,
    TEXTURES,
    Distractor,
    Mode,
    Pool,
    SceneConfig,
    apply_lights_and_distractors,
    resting_half_height,
    sample_lights,
)

Variant = Literal["joint", "ee"]  # joint-position control (gym-aloha's envs) / mocap end-effector control
# gym-aloha's two tasks, which the shipped base is pretrained on, and the downstream task it never saw
# (the benchmark adapts to it): TransferCube mirrored, the left arm picks the cube (placed on the left half
# of the table) and hands it to the right. It reuses TransferCube's scene; its own prompt, poses and reward.
BASE_TASKS = ("transfer_cube", "insertion")
DOWNSTREAM_TASKS = ("transfer_cube_mirrored",)
TASKS = BASE_TASKS + DOWNSTREAM_TASKS

# gym-aloha's MJCF files: (task, variant) -> file under gym_aloha/assets.
_XML = {
    ("transfer_cube", "joint"): "bimanual_viperx_transfer_cube.xml",
    ("transfer_cube", "ee"): "bimanual_viperx_end_effector_transfer_cube.xml",
    ("transfer_cube_mirrored", "joint"): "bimanual_viperx_transfer_cube.xml",
    ("transfer_cube_mirrored", "ee"): "bimanual_viperx_end_effector_transfer_cube.xml",
    ("insertion", "joint"): "bimanual_viperx_insertion.xml",
    ("insertion", "ee"): "bimanual_viperx_end_effector_insertion.xml",
}
# Free-jointed task bodies, in qpos order (7 numbers each after the 16 arm joints).
TASK_BODIES = {"transfer_cube": ("box",), "transfer_cube_mirrored": ("box",), "insertion": ("peg", "socket")}

# Bumped when Hard scenes change physically, so data rendered from older ones is never reused as current
# (the demos' staging records it): 2 = the box table's top at the mesh table's height (it stood 15 mm higher).
HARD_SCENE_REVISION = 2

# Table slab (gym-aloha's tabletop.stl): top at z = 0, x in [-0.61, 0.61], y in [0.22, 0.98].
TABLE_HALF = (0.61, 0.381, 0.015)
TABLE_CENTER_Y = 0.6
# Distractors live in two bands in front of and behind the arms' working strip (objects are sampled in
# y in [0.4, 0.6] and the arms sweep y ~ 0.4-0.6), so the scripted experts never hit them.
_DISTRACTOR_BANDS_Y = ((0.26, 0.32), (0.70, 0.92))
_DISTRACTOR_X = (-0.45, 0.45)
_CLEARANCE = 0.12  # min xy distance between a distractor and a task object / another distractor (m)


@dataclasses.dataclass(frozen=True)
class SceneSample:
    """One episode's scene. For Easy only `table_dz` (0) matters; the rest is None / empty."""

    mode: Mode
    pool: Pool
    table_dz: float = 0.0
    texture: tuple[str, str, float] | None = None
    colour_set: tuple | None = None
    light: tuple | None = None
    light_dirs: tuple[tuple[float, float, float], ...] = ()
    distractors: tuple[Distractor, ...] = ()


def sample_scene(config: SceneConfig, seed: int, object_xy: np.ndarray) -> SceneSample:
    """The scene of episode `seed`. object_xy: [n_objects, 2] task object positions to keep clear of."""
    if config.mode == "easy":
        return SceneSample(mode="easy", pool=config.pool)
    # A stream separate from the object-pose stream (which is gym-aloha's RandomState(seed)).
    rng = np.random.default_rng([int(seed), 0x5CE7E])
    pool = config.pool
    light, dirs = sample_lights(rng, pool, config.extreme_light_rate)
    colours = COLOUR_SETS[pool][rng.integers(len(COLOUR_SETS[pool]))]
    shapes = DISTRACTOR_SHAPES[pool]
    table_dz = float(rng.uniform(-config.max_table_dz, config.max_table_dz))
    placed: list[np.ndarray] = [np.asarray(p, float) for p in np.asarray(object_xy, float).reshape(-1, 2)]
    distractors = []
    for _ in range(int(rng.integers(1, config.max_distractors + 1))):
        shape = shapes[rng.integers(len(shapes))]
        for _try in range(50):  # rejection sampling; the bands have room for far more than 5
            band = _DISTRACTOR_BANDS_Y[rng.integers(2)]
            xy = np.array([rng.uniform(*_DISTRACTOR_X), rng.uniform(*band)])
            if all(np.linalg.norm(xy - p) >= _CLEARANCE for p in placed):
                break
        else:
            continue
        placed.append(xy)
        z = table_dz + resting_half_height(shape)
        jitter = rng.uniform(-0.08, 0.08, 3)
        rgb = tuple(float(c) for c in np.clip(np.asarray(colours[4]) + jitter, 0, 1))
        distractors.append(Distractor(shape=shape, pos=(float(xy[0]), float(xy[1]), float(z)), rgb=rgb))
    return SceneSample(mode="hard", pool=pool, table_dz=table_dz, texture=TEXTURES[pool][rng.integers(len(TEXTURES[pool]))],
                       colour_set=colours, light=light, light_dirs=tuple(dirs), distractors=tuple(distractors))


@functools.cache
def _base_spec(task: str, variant: Variant) -> mujoco.MjSpec:
    from gym_aloha.constants import ASSETS_DIR

    if (task, variant) not in _XML:
        raise ValueError(f"unknown task/variant {task!r}/{variant!r}; tasks: {TASKS}, variants: ('joint', 'ee')")
    return mujoco.MjSpec.from_file(str(ASSETS_DIR / _XML[(task, variant)]))


@functools.cache
def _stock_stat(task: str, variant: Variant) -> tuple[float, tuple[float, ...]]:
    m = _base_spec(task, variant).copy().compile()
    return float(m.stat.extent), tuple(float(c) for c in m.stat.center)


def build_model(task: str, variant: Variant, scene: SceneSample) -> mujoco.MjModel:
    """Compile gym-aloha's scene for `task` with `scene` applied. Easy returns the stock model."""
    spec = _base_spec(task, variant).copy()
    if scene.mode == "hard":
        _apply_hard(spec, scene)
    model = spec.compile()
    # The camera clip planes scale with stat.extent: distractors must not move them (cameras would clip).
    extent, center = _stock_stat(task, variant)
    model.stat.extent = extent
    model.stat.center[:] = center
    return model


def _apply_hard(spec: mujoco.MjSpec, scene: SceneSample) -> None:
    builtin, mark, random = scene.texture
    table_rgb1, table_rgb2, bg_rgb1, bg_rgb2, _ = scene.colour_set
    enum_builtin = {"checker": mujoco.mjtBuiltin.mjBUILTIN_CHECKER, "gradient": mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
                    "flat": mujoco.mjtBuiltin.mjBUILTIN_FLAT}[builtin]
    enum_mark = {"none": mujoco.mjtMark.mjMARK_NONE, "edge": mujoco.mjtMark.mjMARK_EDGE,
                 "cross": mujoco.mjtMark.mjMARK_CROSS, "random": mujoco.mjtMark.mjMARK_RANDOM}[mark]
    mark_rgb = tuple(float(1 - c) for c in table_rgb1)  # contrasting marks
    spec.add_texture(name="hard_sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=enum_builtin, mark=enum_mark,
                     rgb1=bg_rgb1, rgb2=bg_rgb2, markrgb=mark_rgb, random=random, width=64, height=64)
    spec.add_texture(name="hard_table", type=mujoco.mjtTexture.mjTEXTURE_CUBE, builtin=enum_builtin, mark=enum_mark,
                     rgb1=table_rgb1, rgb2=table_rgb2, markrgb=mark_rgb, random=random, width=64, height=64)
    mat = spec.add_material(name="hard_table", texrepeat=[4, 4], texuniform=True)
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "hard_table"
    # The stock table is a mesh without texture coordinates; a box of the same size (same name, so the
    # tasks' contact checks still see "table") can carry the texture.
    table = spec.geom("table")
    table.type = mujoco.mjtGeom.mjGEOM_BOX
    table.meshname = ""
    table.size = list(TABLE_HALF)
    # A box is centred on its frame; the slab's top must stay at the body's z (the mesh's is).
    table.pos = [0.0, 0.0, -TABLE_HALF[2]]
    table.quat = [1, 0, 0, 0]
    table.material = "hard_table"
    table.rgba = [1, 1, 1, 1]
    spec.body("table").pos = [0.0, TABLE_CENTER_Y, scene.table_dz]
    # The midair site marks the transfer point; it moves with the table like everything on it.
    spec.body("midair").pos = [0.0, TABLE_CENTER_Y, 0.2 + scene.table_dz]
    apply_lights_and_distractors(spec, scene.light, scene.light_dirs, scene.distractors)
