"""The ALOHA base's vision stage: SigLIP learns to read the task objects' positions off the policy's cameras
before pi0.5's training starts from it.

Why: pi0.5's SigLIP comes pretrained on web-scale data; the ALOHA base trains from random init on 200 demos,
so the action loss is its only teacher of where the cube is. That signal is weak (the first chunks of
different episodes differ by a few hundredths of a radian, and after a few steps the joint state already
tells where the arm is heading), and a base trained that way steers by the state and never localises the
cube (docs/aloha.md: a linear probe of its image tokens predicts the cube worse than the mean). Regressing
the objects' xyz from labelled renders (`sim/aloha/object_views.py`) teaches the encoder that in minutes; pi0.5's
training then starts with image tokens that carry the layout.

Every camera's renders train the one SigLIP the policy applies to all of them, and z is a label: a base whose
stage read x and y off the top camera alone closed its gripper up to 3 cm above a lowered table (Hard moves
the table by up to 3 cm, which the wrist cameras see as a shift of the whole table). The wrist cameras' rows
count for z only (`xy_cameras`): at the start pose they rarely see the cube, and regressing its x and y
there too cost the top camera's x / y a factor 3 in held-out error. The top camera's rows are drawn
`xy_repeat` times as often, as it alone carries x and y.

The regressor is SigLIP (the model's own variant and width, params under `img`, pi0.5's layout) followed by
a small head on the mean of its tokens, which is dropped afterwards. The mean, not the flattened tokens:
read off the flattened tokens, the layout is told by which token holds the cube, and a policy can only get
at that through an attention that has already learnt to find the cube (a base trained from such a stage was
as blind at step 2000 as one without it, though a per-token linear probe read the cube at R^2 0.95). Read
off the mean, SigLIP spreads the layout over all its tokens, where any attention weights, uniform ones
included, pass it on to the action expert linearly. SigLIP's own head (zero-initialised in openpi, so that
fresh image tokens are equal) starts at N(0, head_init_std^2) here, or no gradient would reach the encoder
through it.
"""

from __future__ import annotations

import dataclasses
import time

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax

from priorvla_jax.data import image_tools
from priorvla_jax.data.augment import augment_images
from priorvla_jax.models import siglip

SCENE_SEED0 = 200_000  # first scene seed of the renders: disjoint from demo (< 1000), validation (5000+) and
#                        evaluation (10000+) seeds, so the stage never sees an evaluated scene


@dataclasses.dataclass(frozen=True)
class VisionStageConfig:
    """The vision stage: SigLIP regresses the task objects' table positions from labelled renders.

    Attributes:
        scenes_per_task: Hard train-pool scenes rendered per task (seeds SCENE_SEED0, SCENE_SEED0 + 1, ...).
        views_per_scene: renders per scene, the objects moved between them (sim/aloha/object_views.py).
        val_fraction: the last scenes of each task, held out to report the localisation error.
        cameras: the aloha cameras rendered; each render is a training row with the same labels.
        xy_cameras: the cameras whose rows count the objects' x and y; the others' count z (the table height).
        xy_repeat: how many times as often an xy camera's training rows are drawn as another camera's.
        steps: optimiser steps.
        batch_size: renders per step.
        lr: Adam learning rate (constant).
        head_init_std: standard deviation of SigLIP's head at the start of the stage.
        seed: initialisation, batch order and colour-jitter seed.
    """

    scenes_per_task: int = 600
    views_per_scene: int = 8
    val_fraction: float = 0.1
    cameras: tuple[str, ...] = ("cam_high", "cam_left_wrist", "cam_right_wrist")
    xy_cameras: tuple[str, ...] = ("cam_high",)
    xy_repeat: int = 2
    steps: int = 5000
    batch_size: int = 64
    lr: float = 3e-4
    head_init_std: float = 0.05
    seed: int = 0


class Localizer(nn.Module):
    """images [B, H, W, 3] in [-1, 1] -> object positions [B, num_labels] (normalised)."""

    siglip_variant: str
    width: int
    num_labels: int

    @nn.compact
    def __call__(self, images):
        tokens = siglip.Module(siglip.get_config(self.siglip_variant), num_classes=self.width, remat="none",
                               name="img")(images)
        x = nn.gelu(nn.Dense(64, name="probe_hidden")(jnp.mean(tokens, axis=1)))  # [B, N, W] -> [B, W]
        return nn.Dense(self.num_labels, name="probe_out")(x)


def split_scenes(n_per_task: int, num_tasks: int, views: int, val_fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Row indices (train, val) of renders laid out task-major, scene-major, `views` rows per scene."""
    n_val = max(1, int(round(n_per_task * val_fraction))) if n_per_task > 1 else 0
    train, val = [], []
    for t in range(num_tasks):
        for s in range(n_per_task):
            rows = range((t * n_per_task + s) * views, (t * n_per_task + s + 1) * views)
            (val if s >= n_per_task - n_val else train).extend(rows)
    return np.asarray(train, np.int64), np.asarray(val, np.int64)


def stack_cameras(views: dict[str, np.ndarray], cameras: tuple[str, ...], train_rows: np.ndarray,
                  val_rows: np.ndarray, xy_cameras: tuple[str, ...] | None = None, xy_repeat: int = 1,
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """Every camera's renders as rows of one set, camera-major, the labels repeated per camera.

    views: render_views' output (N renders per camera, labels xyz per object). xy_cameras: the cameras whose
    rows keep their x and y labels; the other cameras' rows keep z only (None: every camera keeps all).
    xy_repeat: how many times an xy camera's rows appear in the train rows (uniform draws from them then
    see it that much more often).
    -> (images [C * N, 3, H, W], labels, mask [C * N, K], train rows, {camera: its validation rows}); a scene
    held out is held out in every camera.
    """
    missing = [c for c in cameras if f"images/{c}" not in views]
    if missing:
        raise ValueError(f"the renders hold no images for cameras {missing}; rendered: "
                         f"{sorted(k.removeprefix('images/') for k in views if k.startswith('images/'))}")
    n = len(views["xyz"])
    images = np.concatenate([views[f"images/{c}"] for c in cameras])
    is_z = np.arange(views["mask"].shape[1]) % 3 == 2
    keep = [views["mask"] if xy_cameras is None or c in xy_cameras else views["mask"] & is_z for c in cameras]
    labels, mask = np.tile(views["xyz"], (len(cameras), 1)), np.concatenate(keep)
    if xy_repeat < 1:
        raise ValueError(f"xy_repeat must be a positive count, got {xy_repeat}")
    repeat = [xy_repeat if xy_cameras is None or c in xy_cameras else 1 for c in cameras]
    train = np.concatenate([np.tile(train_rows + i * n, r) for i, r in enumerate(repeat)])
    return images, labels, mask, train, {c: val_rows + i * n for i, c in enumerate(cameras)}


def train_localizer(siglip_variant: str, width: int, images: np.ndarray, labels: np.ndarray, mask: np.ndarray,
                    train_rows: np.ndarray, val_rows: np.ndarray | dict[str, np.ndarray], config: VisionStageConfig,
                    log=print) -> tuple[dict, dict]:
    """images: uint8 [N, 3, H, W]; labels (metres), mask: [N, K]; val_rows: rows, or {group: rows}.

    -> (SigLIP params in pi0.5's `PaliGemma/img` layout, {"train_loss": final, "val_rmse_m": per label over
    every validation row (None for a label no row counts), "val_rmse_m_by": {group: per label} when val_rows
    names groups, ...}).
    """
    k = labels.shape[1]
    m = mask[train_rows]
    mean = np.where(m.any(0), (labels[train_rows] * m).sum(0) / np.maximum(m.sum(0), 1), 0.0).astype(np.float32)
    var = ((labels[train_rows] - mean) ** 2 * m).sum(0) / np.maximum(m.sum(0), 1)
    std = np.where(var > 0, np.sqrt(var), 1.0).astype(np.float32)
    model = Localizer(siglip_variant, width, k)
    h, w = images.shape[2:]
    key = jax.random.key(config.seed)
    k_init, k_head = jax.random.split(key)
    params = model.init(k_init, jnp.zeros((1, h, w, 3), jnp.float32))["params"]
    params = jax.tree_util.tree_map(lambda x: x, params)  # a mutable copy
    head = params["img"]["head"]
    params["img"]["head"] = dict(head, kernel=config.head_init_std * jax.random.normal(k_head, head["kernel"].shape))
    tx = optax.adam(config.lr)
    opt = tx.init(params)

    def to_unit(batch_uint8):  # [B, 3, H, W] uint8 -> [B, H, W, 3] in [-1, 1], as the policy pipeline does
        return image_tools.uint8_to_unit_range(batch_uint8.transpose(0, 2, 3, 1))

    @jax.jit
    def step(params, opt, images, target, valid, aug_key, ids):
        images = augment_images(aug_key, {"base_0_rgb": images}, ids, geometric=False)["base_0_rgb"]

        def loss_fn(p):
            err = (model.apply({"params": p}, images) - target) ** 2
            return jnp.sum(jnp.where(valid, err, 0.0)) / jnp.maximum(jnp.sum(valid), 1)

        loss, grads = jax.value_and_grad(loss_fn)(params)
        updates, opt = tx.update(grads, opt, params)
        return optax.apply_updates(params, updates), opt, loss

    predict = jax.jit(lambda p, x: model.apply({"params": p}, x))
    rng = np.random.default_rng(config.seed)
    target = (labels - mean) / std
    t0, loss = time.perf_counter(), float("nan")
    for i in range(1, config.steps + 1):
        rows = train_rows[rng.integers(0, len(train_rows), config.batch_size)]
        aug_key = jax.random.fold_in(jax.random.key(config.seed + 1), i)
        params, opt, loss = step(params, opt, to_unit(images[rows]), target[rows], mask[rows], aug_key,
                                 jnp.arange(config.batch_size))
        if log and (i % 250 == 0 or i == config.steps):
            log(f"  vision stage step {i}/{config.steps}: loss {float(loss):.4f} ({time.perf_counter() - t0:.0f} s)")
    def rmse(rows):
        pred = np.concatenate([np.asarray(predict(params, to_unit(images[rows[j:j + 128]])))
                               for j in range(0, len(rows), 128)]) * std + mean
        err, n = ((pred - labels[rows]) ** 2 * mask[rows]).sum(0), mask[rows].sum(0)
        return [float(np.sqrt(e / c)) if c else None for e, c in zip(err, n)]  # None: no row counts that label

    groups = val_rows if isinstance(val_rows, dict) else None
    all_val = np.concatenate(list(groups.values())) if groups else np.asarray(val_rows)
    report = {"head": "MLP (64 GELU units) on the mean of the tokens", "train_loss": float(loss),
              "val_rmse_m": rmse(all_val) if len(all_val) else None}
    if groups:
        report["val_rmse_m_by"] = {g: rmse(rows) for g, rows in groups.items() if len(rows)}
    return params["img"], {**report, "label_std_m": std.tolist(), "seconds": round(time.perf_counter() - t0, 1)}
