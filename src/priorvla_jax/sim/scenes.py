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

Mode = Literal["easy", "hard"]
Pool = Literal["train", "eval"]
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

# --- The two pools. Entries are values, not just names, and no value appears in both pools. ---
# Procedural textures: (MuJoCo builtin, mark, random-dot probability).
TEXTURES: dict[str, tuple[tuple[str, str, float], ...]] = {
    "train": (("checker", "none", 0.0), ("gradient", "none", 0.0), ("flat", "random", 0.05), ("checker", "edge", 0.0)),
    "eval": (("flat", "cross", 0.0), ("gradient", "random", 0.1), ("checker", "cross", 0.0), ("flat", "edge", 0.0)),
}
# Colour sets: (table rgb1, table rgb2, background rgb1, background rgb2, distractor rgb).
COLOUR_SETS: dict[str, tuple[tuple[tuple[float, float, float], ...], ...]] = {
    "train": (
        ((0.45, 0.30, 0.18), (0.35, 0.22, 0.12), (0.80, 0.80, 0.75), (0.50, 0.50, 0.45), (0.20, 0.60, 0.30)),
        ((0.70, 0.70, 0.70), (0.55, 0.55, 0.55), (0.30, 0.40, 0.55), (0.10, 0.15, 0.25), (0.90, 0.80, 0.10)),
        ((0.15, 0.25, 0.15), (0.05, 0.12, 0.05), (0.60, 0.50, 0.40), (0.30, 0.25, 0.20), (0.95, 0.55, 0.10)),
        ((0.85, 0.80, 0.65), (0.70, 0.62, 0.45), (0.20, 0.20, 0.20), (0.05, 0.05, 0.05), (0.40, 0.20, 0.60)),
        ((0.30, 0.30, 0.45), (0.20, 0.20, 0.32), (0.90, 0.85, 0.90), (0.70, 0.60, 0.70), (0.10, 0.70, 0.70)),
        ((0.55, 0.15, 0.45), (0.40, 0.10, 0.30), (0.55, 0.75, 0.55), (0.25, 0.45, 0.25), (0.95, 0.95, 0.95)),
    ),
    "eval": (
        ((0.10, 0.35, 0.45), (0.05, 0.22, 0.30), (0.95, 0.70, 0.50), (0.60, 0.35, 0.20), (0.60, 0.90, 0.20)),
        ((0.90, 0.90, 0.30), (0.70, 0.70, 0.15), (0.15, 0.30, 0.20), (0.05, 0.12, 0.08), (0.85, 0.35, 0.75)),
        ((0.38, 0.38, 0.36), (0.25, 0.25, 0.24), (0.45, 0.20, 0.20), (0.20, 0.08, 0.08), (0.25, 0.45, 0.95)),
        ((0.95, 0.60, 0.65), (0.75, 0.45, 0.50), (0.75, 0.90, 1.00), (0.40, 0.60, 0.80), (0.35, 0.25, 0.10)),
    ),
}
# Distractor shapes: (MuJoCo geom type, size). Sizes are half-extents (MuJoCo convention).
DISTRACTOR_SHAPES: dict[str, tuple[tuple[str, tuple[float, ...]], ...]] = {
    # The pools share no geom type, not just no size: spheres, capsules, boxes vs ellipsoids, cylinders.
    "train": (("sphere", (0.025,)), ("capsule", (0.015, 0.03)), ("box", (0.02, 0.035, 0.02)), ("box", (0.03, 0.03, 0.012))),
    "eval": (("ellipsoid", (0.035, 0.02, 0.02)), ("cylinder", (0.015, 0.04)), ("cylinder", (0.03, 0.015)), ("ellipsoid", (0.02, 0.02, 0.035))),
}
# Light settings: (directional diffuse level, headlight ambient, RGB tint). The last entry of each pool is
# the extreme one, drawn at `extreme_light_rate`.
LIGHTS: dict[str, tuple[tuple[float, float, tuple[float, float, float]], ...]] = {
    "train": ((0.30, 0.40, (1.0, 1.0, 1.0)), (0.35, 0.35, (1.0, 0.85, 0.70)), (0.30, 0.40, (0.75, 0.85, 1.0)),
              (0.15, 0.25, (1.0, 1.0, 0.9)), (0.03, 0.08, (1.0, 1.0, 1.0))),
    "eval": ((0.40, 0.30, (1.0, 0.70, 0.45)), (0.25, 0.45, (0.70, 1.0, 0.95)), (0.20, 0.50, (0.95, 0.90, 1.0)),
             (0.95, 0.85, (1.0, 1.0, 1.0))),
}

# Bumped when Hard scenes change physically, so data rendered from older ones is never reused as current
# (sim/demos.py records it): 2 = the box table's top at the mesh table's height (it stood 15 mm higher).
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
class SceneConfig:
    """Easy (the stock scene) or Hard (randomised appearance, from one of two disjoint pools).

    Attributes:
        mode: "easy" (stock scene, nothing randomised) or "hard".
        pool: which disjoint pool of appearances Hard draws from ("train" for demos, "eval" for evaluation).
        extreme_light_rate: probability of the pool's extreme light setting in Hard.
        max_distractors: Hard puts 1..max_distractors distractors on the table.
        max_table_dz: table height perturbation bound (m).
    """

    mode: Mode = "easy"
    pool: Pool = "train"
    extreme_light_rate: float = 0.05
    max_distractors: int = 5
    max_table_dz: float = 0.03

    def __post_init__(self):
        if self.mode not in ("easy", "hard"):
            raise ValueError(f"SceneConfig.mode must be 'easy' or 'hard', got {self.mode!r}")
        if self.pool not in ("train", "eval"):
            raise ValueError(f"SceneConfig.pool must be 'train' or 'eval', got {self.pool!r}")
        if not 0.0 <= self.extreme_light_rate <= 1.0:
            raise ValueError(f"SceneConfig.extreme_light_rate must be in [0, 1], got {self.extreme_light_rate}")
        if not 1 <= self.max_distractors <= 5:
            raise ValueError(f"SceneConfig.max_distractors must be in 1..5, got {self.max_distractors}")
        if not 0.0 <= self.max_table_dz <= 0.03:
            raise ValueError(f"SceneConfig.max_table_dz must be in [0, 0.03] m, got {self.max_table_dz}")


@dataclasses.dataclass(frozen=True)
class Distractor:
    shape: tuple[str, tuple[float, ...]]
    pos: tuple[float, float, float]
    rgb: tuple[float, float, float]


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
        z = table_dz + _resting_half_height(shape)
        jitter = rng.uniform(-0.08, 0.08, 3)
        rgb = tuple(float(c) for c in np.clip(np.asarray(colours[4]) + jitter, 0, 1))
        distractors.append(Distractor(shape=shape, pos=(float(xy[0]), float(xy[1]), float(z)), rgb=rgb))
    return SceneSample(mode="hard", pool=pool, table_dz=table_dz, texture=TEXTURES[pool][rng.integers(len(TEXTURES[pool]))],
                       colour_set=colours, light=light, light_dirs=tuple(dirs), distractors=tuple(distractors))


def sample_lights(rng: np.random.Generator, pool: Pool, extreme_light_rate: float) -> tuple[tuple, list]:
    """A light setting of the pool (its extreme one at `extreme_light_rate`) and three directional lights
    pointing down at random azimuths (elevation 35-70 degrees)."""
    lights = LIGHTS[pool]
    light = lights[-1] if rng.random() < extreme_light_rate else lights[rng.integers(len(lights) - 1)]
    dirs = []
    for _ in range(3):
        az, el = rng.uniform(0, 2 * np.pi), rng.uniform(np.deg2rad(35), np.deg2rad(70))
        dirs.append((float(np.cos(az) * np.cos(el)), float(np.sin(az) * np.cos(el)), float(-np.sin(el))))
    return light, dirs


GEOM_TYPES = {"sphere": mujoco.mjtGeom.mjGEOM_SPHERE, "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
              "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER, "box": mujoco.mjtGeom.mjGEOM_BOX,
              "ellipsoid": mujoco.mjtGeom.mjGEOM_ELLIPSOID}


def apply_lights_and_distractors(spec: mujoco.MjSpec, light: tuple, light_dirs, distractors, **geom_options) -> None:
    """A Hard scene's light setting on the spec's lights and headlight, and its distractors as bodies added
    to the world (geom_options: extra geom attributes, e.g. contype=0, conaffinity=0 for visual-only ones)."""
    level, ambient, tint = light
    for spec_light, d in zip(spec.lights, light_dirs):
        spec_light.diffuse = [level * t for t in tint]
        spec_light.specular = [0.5 * level] * 3
        spec_light.dir = list(d)
    spec.visual.headlight.ambient = [ambient * t for t in tint]
    spec.visual.headlight.diffuse = [0.5 * ambient * t for t in tint]
    for i, dist in enumerate(distractors):
        kind, size = dist.shape
        body = spec.worldbody.add_body(name=f"distractor_{i}", pos=list(dist.pos))
        full = list(size) + [0.0] * (3 - len(size))
        body.add_geom(name=f"distractor_{i}", type=GEOM_TYPES[kind], size=full, rgba=[*dist.rgb, 1.0], group=1,
                      **geom_options)


def _resting_half_height(shape: tuple[str, tuple[float, ...]]) -> float:
    kind, size = shape
    if kind == "sphere":
        return size[0]
    if kind == "capsule":  # upright: radius + half-length
        return size[0] + size[1]
    if kind == "cylinder":
        return size[1]
    return size[2]  # box, ellipsoid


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
