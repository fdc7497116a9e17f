"""Easy and Hard scenes of Meta-World's Sawyer table, as the ALOHA harness has them.

Easy is Meta-World's stock scene. Hard is visual out-of-distribution on top of the benchmark's own
randomised object and goal positions: the table, floor, wall and sky get a procedural texture and a colour
set, the lights a level, tint and directions (with a small rate of extreme lighting), and 1-5 static
distractors stand on the table's edges. All of it draws from the ALOHA scenes' two disjoint pools
(`priorvla_jax.sim.appearance`: no texture, colour set, distractor shape or light setting appears in both), so
an episode in the "eval" pool is out of distribution for a policy trained on "train"-pool demos.

Nothing of Hard touches the physics: the distractors are visual geoms (no contacts) added after every body
of the stock model, so body, joint and geom ids, qpos layout and the scripted policies' behaviour are the
stock scene's. A scene is a pure function of (config, seed).
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from priorvla_jax.sim import appearance
from priorvla_jax.sim.appearance import SceneConfig  # noqa: F401  (the same Easy / Hard / pool settings)

# Bumped when Hard scenes change, so demos rendered from older ones are never reused (demos.py records it).
HARD_SCENE_REVISION = 1
# Distractors stand inside the retaining wall (table top z = 0, x in [-0.69, 0.69], y in [0.21, 0.99]) on
# the left and right strips; Meta-World places its objects within |x| <= 0.4 (the plate-slide-side cabinets
# reach x = -0.4), so the strips stay clear of them and of the arm's paths.
_DISTRACTOR_STRIPS_X = ((-0.64, -0.47), (0.47, 0.64))
_DISTRACTOR_Y = (0.3, 0.9)
_CLEARANCE = 0.1


@dataclasses.dataclass(frozen=True)
class SceneSample:
    """One episode's scene; Easy has only mode and pool."""

    mode: str
    pool: str
    texture: tuple[str, str, float] | None = None
    colour_set: tuple | None = None
    light: tuple | None = None
    light_dirs: tuple[tuple[float, float, float], ...] = ()
    distractors: tuple[appearance.Distractor, ...] = ()


def sample_scene(config: appearance.SceneConfig, seed: int) -> SceneSample:
    """The scene of episode `seed` (a random stream apart from Meta-World's object / goal positions)."""
    if config.mode == "easy":
        return SceneSample(mode="easy", pool=config.pool)
    rng = np.random.default_rng([int(seed), 0x4D57])
    pool = config.pool
    light, dirs = appearance.sample_lights(rng, pool, config.extreme_light_rate)
    colours = appearance.COLOUR_SETS[pool][rng.integers(len(appearance.COLOUR_SETS[pool]))]
    texture = appearance.TEXTURES[pool][rng.integers(len(appearance.TEXTURES[pool]))]
    shapes = appearance.DISTRACTOR_SHAPES[pool]
    placed: list[np.ndarray] = []
    distractors = []
    for _ in range(int(rng.integers(1, config.max_distractors + 1))):
        shape = shapes[rng.integers(len(shapes))]
        for _try in range(50):
            xy = np.array([rng.uniform(*_DISTRACTOR_STRIPS_X[rng.integers(2)]), rng.uniform(*_DISTRACTOR_Y)])
            if all(np.linalg.norm(xy - p) >= _CLEARANCE for p in placed):
                break
        else:
            continue
        placed.append(xy)
        rgb = tuple(float(c) for c in np.clip(np.asarray(colours[4]) + rng.uniform(-0.08, 0.08, 3), 0, 1))
        z = appearance.resting_half_height(shape)
        distractors.append(appearance.Distractor(shape=shape, pos=(float(xy[0]), float(xy[1]), float(z)), rgb=rgb))
    return SceneSample(mode="hard", pool=pool, texture=texture, colour_set=colours, light=light,
                       light_dirs=tuple(dirs), distractors=tuple(distractors))


_BUILTIN = {"checker": mujoco.mjtBuiltin.mjBUILTIN_CHECKER, "gradient": mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
            "flat": mujoco.mjtBuiltin.mjBUILTIN_FLAT}
_MARK = {"none": mujoco.mjtMark.mjMARK_NONE, "edge": mujoco.mjtMark.mjMARK_EDGE, "cross": mujoco.mjtMark.mjMARK_CROSS,
         "random": mujoco.mjtMark.mjMARK_RANDOM}
def _texture(spec: mujoco.MjSpec, name: str, kind, scene: SceneSample, rgb1, rgb2) -> None:
    builtin, mark, random = scene.texture
    spec.add_texture(name=name, type=kind, builtin=_BUILTIN[builtin], mark=_MARK[mark], rgb1=list(rgb1),
                     rgb2=list(rgb2), markrgb=[float(1 - c) for c in rgb1], random=random, width=64, height=64)


def build_model(xml_path: str, scene: SceneSample) -> mujoco.MjModel:
    """Compile a Meta-World task's MJCF with `scene` applied (Easy: the stock model)."""
    spec = mujoco.MjSpec.from_file(xml_path)
    if scene.mode == "hard":
        apply_hard(spec, scene)
    return spec.compile()


def apply_hard(spec: mujoco.MjSpec, scene: SceneSample) -> None:
    table1, table2, bg1, bg2, _ = scene.colour_set
    cube, flat2d = mujoco.mjtTexture.mjTEXTURE_CUBE, mujoco.mjtTexture.mjTEXTURE_2D
    _texture(spec, "hard_table", cube, scene, table1, table2)
    _texture(spec, "hard_floor", flat2d, scene, bg1, bg2)
    _texture(spec, "hard_wall", cube, scene, table2, table1)
    rgb = mujoco.mjtTextureRole.mjTEXROLE_RGB
    # hand-insert and sweep-into have no wall (no wall_metal material): their Hard scenes retexture the rest.
    for material, texture in (("table_wood", "hard_table"), ("basic_floor", "hard_floor"), ("wall_metal", "hard_wall")):
        if (m := spec.material(material)) is not None:
            m.textures[rgb] = texture
        elif material != "wall_metal":
            raise ValueError(f"the Meta-World scene has no {material!r} material for the Hard scene's texture")
    if (wall := spec.material("wall_metal")) is not None:
        wall.reflectance = 0.0  # the stock mirror-like wall would show the stock floor
    for tex in spec.textures:
        if tex.type == mujoco.mjtTexture.mjTEXTURE_SKYBOX:
            tex.builtin, tex.rgb1, tex.rgb2 = mujoco.mjtBuiltin.mjBUILTIN_GRADIENT, list(bg1), list(bg2)
    # Visual-only distractors: no contacts, so the physics stays the stock scene's.
    appearance.apply_lights_and_distractors(spec, scene.light, scene.light_dirs, scene.distractors, contype=0,
                                              conaffinity=0)
