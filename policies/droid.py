"""DROID (Franka, joint-velocity or joint-position actions), as openpi's DROID example client talks to it.

Request: "observation/exterior_image_1_left", "observation/wrist_image_left" (HWC), "observation/joint_position"
[7], "observation/gripper_position" [1] or a scalar, "prompt".
Model: base <- exterior image 1 (left), left wrist <- wrist image (left), right wrist missing.
State: joint position (7) then gripper (1). Actions: 8; model output cut to the first 8.
Delta mask: none for the velocity action space; (7, -1) for joint-position configs.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from priorvla_jax.data import policy_base as pb

JOINT_DIM = 7
STATE_DIM = 8
ACTION_DIM = 8
ASSET_ID = "droid"
DEFAULT_REPACK: tuple[tuple[pb.RequestPath, str], ...] = (
    (("observation/exterior_image_1_left",), "exterior_image_1_left"),
    (("observation/wrist_image_left",), "wrist_image_left"),
    (("observation/joint_position",), "joint_position"),
    (("observation/gripper_position",), "gripper_position"),
    (("actions",), "actions"),
    (("prompt",), "task"),
)


def state_and_actions(request: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray | None]:
    where = "droid request"
    joints = pb.float_array(
        pb.get_path(request, ("observation/joint_position",), where=where),
        key="observation/joint_position", last_dim=JOINT_DIM, where=where,
    )
    gripper = np.asarray(pb.get_path(request, ("observation/gripper_position",), where=where))
    # Clients send [1] or a bare scalar (batched: [..., 1] or [...]); normalise to [..., 1].
    if gripper.ndim == joints.ndim - 1:
        gripper = gripper[..., None]
    gripper = pb.float_array(gripper, key="observation/gripper_position", last_dim=1, where=where)
    if gripper.shape[:-1] != joints.shape[:-1]:
        raise pb.DataShapeError(
            f"{where}: 'observation/gripper_position' batch shape {gripper.shape[:-1]} does not match "
            f"'observation/joint_position' batch shape {joints.shape[:-1]}"
        )
    state = np.concatenate([joints, gripper], axis=-1)
    return state, pb.optional_actions(request, action_dim=ACTION_DIM, where=where)


def inputs(request: Mapping[str, Any]) -> dict:
    where = "droid request"
    state, actions = state_and_actions(request)
    images, masks = pb.assemble_cameras(
        {
            "base_0_rgb": pb.image_at(request, ("observation/exterior_image_1_left",), layout="auto", where=where),
            "left_wrist_0_rgb": pb.image_at(request, ("observation/wrist_image_left",), layout="auto", where=where),
        },
        where=where,
    )
    return pb.finish_sample(request, images, masks, state, actions, where=where)


def outputs(data: Mapping[str, Any]) -> dict:
    return {"actions": pb.model_actions(data, action_dim=ACTION_DIM, where="droid outputs")}


def make_policy(
    *, joint_position_actions: bool = False, default_prompt: str | None = None, asset_id: str = ASSET_ID
) -> pb.PolicySpec:
    """`joint_position_actions`: the config predicts joint positions (delta joints, absolute gripper)."""
    return pb.PolicySpec(
        name="droid",
        state_dim=STATE_DIM,
        action_dim=ACTION_DIM,
        asset_id=asset_id,
        default_prompt=default_prompt,
        delta_mask=pb.make_bool_mask(JOINT_DIM, -1) if joint_position_actions else None,
        repack=DEFAULT_REPACK,
        state_and_actions=state_and_actions,
        inputs=inputs,
        outputs=outputs,
    )
