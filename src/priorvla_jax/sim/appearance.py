"""The appearance of Hard scenes, shared by every benchmark's simulator: two disjoint pools ("train",
"eval") of procedural textures, colour sets, distractor shapes and light settings, the Easy / Hard scene
settings, and the lights and distractors added to a MuJoCo spec. A benchmark's own scenes (sim/aloha/,
sim/metaworld/) decide where things go; the pools decide what they look like, so a policy trained on
train-pool scenes is out of distribution in eval-pool ones on every benchmark alike."""

from __future__ import annotations

import dataclasses
from typing import Literal

import mujoco
import numpy as np

Mode = Literal["easy", "hard"]
Pool = Literal["train", "eval"]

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


def resting_half_height(shape: tuple[str, tuple[float, ...]]) -> float:
    kind, size = shape
    if kind == "sphere":
        return size[0]
    if kind == "capsule":  # upright: radius + half-length
        return size[0] + size[1]
    if kind == "cylinder":
        return size[1]
    return size[2]  # box, ellipsoid
