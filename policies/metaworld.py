"""Meta-World's Sawyer (sim/metaworld/): one or more fixed cameras, the hand's xyz and gripper opening.

Request: "state" [4] = [hand x, y, z (m), gripper opening in [0, 1]], "images" {camera name: CHW uint8}
with the base camera (default "corner") required and an optional "gripper" camera, optional "prompt".
Model: base <- the base camera, left wrist <- "gripper"; the right wrist is zeros with mask False.
Actions: 4 = [dx, dy, dz, gripper] in [-1, 1], Meta-World's own (hand motion per step, 1 = close): already
relative, so no delta mask; they are padded to the model's action dim by the shared transforms and cut
back to 4 here.
"""

from __future__ import annotations

from collections.abc import Mapping
import functools
from typing import Any

import numpy as np

from priorvla_jax.data import policy_base as pb
from priorvla_jax.data.errors import DataKeyError

STATE_DIM = 4
ACTION_DIM = 4
ASSET_ID = "metaworld"
WRIST_CAMERA = "gripper"
CAMERA_NAMES = ("corner", "corner2", "corner3", "topview", "gripper", "behind_gripper")  # sim/metaworld/env.py's


def _repack(base_camera: str) -> tuple[tuple[pb.RequestPath, str], ...]:
    return (
        (("images", base_camera), f"observation.images.{base_camera}"),
        (("state",), "observation.state"),
        (("actions",), "action"),
        (("prompt",), "task"),
    )


def state_and_actions(request: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray | None]:
    where = "metaworld request"
    state = pb.float_array(pb.get_path(request, ("state",), where=where), key="state", last_dim=STATE_DIM, where=where)
    return state, pb.optional_actions(request, action_dim=ACTION_DIM, where=where)


def inputs(request: Mapping[str, Any], *, base_camera: str) -> dict:
    where = "metaworld request"
    state, actions = state_and_actions(request)
    cams = pb.get_path(request, ("images",), where=where)
    if not isinstance(cams, Mapping):
        raise pb.DataDtypeError(f"{where}: 'images' must be a dict of camera name -> CHW image, got {type(cams).__name__}")
    allowed = {base_camera, WRIST_CAMERA}
    if unknown := set(cams) - allowed:
        raise DataKeyError(f"{where}: unknown cameras {sorted(unknown)} under 'images'; this policy reads "
                           f"{sorted(allowed)} (base camera {base_camera!r})")
    if base_camera not in cams:
        raise DataKeyError(f"{where}: missing key 'images/{base_camera}' (the base camera); got cameras {sorted(cams)}")
    sources = {"base_0_rgb": pb.image_at(request, ("images", base_camera), layout="chw", where=where)}
    if WRIST_CAMERA in cams:
        sources["left_wrist_0_rgb"] = pb.image_at(request, ("images", WRIST_CAMERA), layout="chw", where=where)
    images, masks = pb.assemble_cameras(sources, where=where)
    return pb.finish_sample(request, images, masks, state, actions, where=where)


def outputs(data: Mapping[str, Any]) -> dict:
    return {"actions": pb.model_actions(data, action_dim=ACTION_DIM, where="metaworld outputs")}


def make_policy(*, base_camera: str = "corner", default_prompt: str | None = None, asset_id: str = ASSET_ID) -> pb.PolicySpec:
    """`base_camera`: which of the env's fixed cameras is the model's base camera."""
    if base_camera not in CAMERA_NAMES or base_camera == WRIST_CAMERA:
        raise ValueError(f"metaworld policy: base_camera must be a fixed camera of {CAMERA_NAMES} (not "
                         f"{WRIST_CAMERA!r}), got {base_camera!r}")
    return pb.PolicySpec(
        name="metaworld",
        state_dim=STATE_DIM,
        action_dim=ACTION_DIM,
        asset_id=asset_id,
        default_prompt=default_prompt,
        delta_mask=None,
        repack=_repack(base_camera),
        state_and_actions=state_and_actions,
        inputs=functools.partial(inputs, base_camera=base_camera),
        outputs=outputs,
    )
