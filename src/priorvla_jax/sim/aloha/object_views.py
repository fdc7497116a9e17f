"""Labelled renders for the ALOHA base's vision stage: camera images of a task's scene with the task objects at
known table positions (no expert, no episode).

Per scene seed, `views_per_scene` renders: the first with the seed's own object poses, the others with the
objects moved to fresh poses from the task's sampler (same scene, lights and distractors; a moved object may
overlap a distractor). The arms stay at the start pose. Labels are the objects' xyz [n_objects * 3] in
metres: TransferCube's cube; Insertion's peg, then socket. z is where the object rests, so it carries Hard's
table height (+-3 cm), which a policy must see to close the gripper at the right height.
"""

from __future__ import annotations

import concurrent.futures
import multiprocessing

import numpy as np

from priorvla_jax.sim.aloha import env as env_lib
from priorvla_jax.sim.aloha import scenes

NUM_LABELS = 6  # the most any task has: Insertion's peg xyz + socket xyz


def _view_pose_seed(seed: int, view: int) -> int:
    # A pose stream per (scene, view) that never coincides with an episode seed's own (those are < 2**31).
    return (2**31 + seed * 97 + view) % 2**32


def render_views(task: str, mode: str, pool: str, seeds, views_per_scene: int, size: int,
                 cameras: tuple[str, ...] = ("cam_high",)) -> dict[str, np.ndarray]:
    """-> {"images/<cam>": uint8 [N, 3, size, size], "xyz": float32 [N, NUM_LABELS], "mask": bool [N, NUM_LABELS]}."""
    import mujoco

    if views_per_scene < 1:
        raise ValueError(f"views_per_scene must be positive, got {views_per_scene}")
    scene = scenes.SceneConfig(mode=mode, pool=pool)
    env = env_lib.AlohaSimEnv(env_lib.SimConfig(task=task, cameras=cameras, height=size, width=size, scene=scene))
    images = {c: [] for c in cameras}
    labels = []
    for seed in seeds:
        env.reset(int(seed))
        for view in range(views_per_scene):
            if view:
                poses = env_lib.sample_object_poses(task, _view_pose_seed(int(seed), view))
                env.data.qpos[16:] = env_lib.place_objects(poses, env.scene.table_dz).ravel()
                env.data.qvel[:] = 0
                mujoco.mj_forward(env.model, env.data)
            for c, img in env.render().items():
                images[c].append(img)
            labels.append(env.object_poses()[:, :3].ravel())
    env.close()
    n = len(labels)
    xyz = np.zeros((n, NUM_LABELS), np.float32)
    width = len(labels[0]) if n else 0
    xyz[:, :width] = np.asarray(labels, np.float32).reshape(n, width)
    mask = np.zeros((n, NUM_LABELS), bool)
    mask[:, :width] = True
    return {**{f"images/{c}": np.stack(v) for c, v in images.items()}, "xyz": xyz, "mask": mask}


def render_views_parallel(tasks, mode: str, pool: str, seeds, views_per_scene: int, size: int,
                          cameras: tuple[str, ...] = ("cam_high",), workers: int = 1) -> dict[str, np.ndarray]:
    """render_views for every task with the seeds split into `workers` contiguous blocks (one process each),
    concatenated in (task, seed) order: the result does not depend on `workers`."""
    seeds = [int(s) for s in seeds]
    workers = max(1, min(int(workers), len(seeds)))
    blocks = [list(b) for b in np.array_split(np.asarray(seeds, np.int64), workers)]
    jobs = [(t, mode, pool, [int(s) for s in b], views_per_scene, size, cameras) for t in tasks for b in blocks]
    if workers > 1:
        ctx = multiprocessing.get_context("spawn")  # MuJoCo's GL context does not survive fork
        with concurrent.futures.ProcessPoolExecutor(workers, mp_context=ctx) as executor:
            parts = list(executor.map(_render_job, jobs))
    else:
        parts = [_render_job(j) for j in jobs]
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _render_job(args) -> dict[str, np.ndarray]:
    return render_views(*args)
